//! A team of threads that stays awake while one ball grows the mesh and shares out each generation's pivots.
//!
//! A generation of the front takes a few hundred microseconds to pivot; handing it to a thread pool whose
//! threads fall asleep between generations costs a wake-up per generation, a good part of the work itself on
//! two cores. The team's helpers instead wait by spinning (then yielding, then napping when no generation comes
//! for a while) and take chunks of the posted generation off a shared counter, the posting thread with them.

use std::sync::RwLock;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use super::landing::Scratch;

/// An edge `a → b` of the front with the third corner `c` of its face.
pub(crate) type Pivot = (u32, u32, u32);

/// Pivots taken off the shared counter at a time.
const CHUNK: usize = 8;
/// No landing (in a result slot).
const NONE: u32 = u32::MAX;
/// A waiting helper spins this many rounds before it yields between looks.
const SPIN_ROUNDS: u32 = 1 << 12;
/// A helper that has seen no generation for this long naps between looks.
const NAP_AFTER: Duration = Duration::from_millis(2);
/// How long such a nap lasts.
const NAP: Duration = Duration::from_micros(50);

/// What the helpers share with the posting thread.
struct Shared {
    /// How many generations were posted.
    posted: AtomicUsize,
    /// The team is done.
    stop: AtomicBool,
    /// The posted generation and its results; written only while no helper reads it.
    work: RwLock<Work>,
}

struct Work {
    pivots: Vec<Pivot>,
    landed: Vec<AtomicU32>,
    /// The next pivot to take.
    next: AtomicUsize,
    /// Pivots done.
    done: AtomicUsize,
}

/// The team as the posting thread sees it.
pub(crate) struct Team<'s, F> {
    shared: &'s Shared,
    land: &'s F,
    helpers: usize,
}

/// Runs `body` with a team of `helpers` extra threads that pivot with `land`, and stops them after it.
pub(crate) fn with_team<F, R>(helpers: usize, land: &F, body: impl FnOnce(&Team<'_, F>) -> R) -> R
where
    F: Fn(&Pivot, &mut Scratch) -> Option<u32> + Sync,
{
    let shared = Shared {
        posted: AtomicUsize::new(0),
        stop: AtomicBool::new(false),
        work: RwLock::new(Work {
            pivots: Vec::new(),
            landed: Vec::new(),
            next: AtomicUsize::new(0),
            done: AtomicUsize::new(0),
        }),
    };
    std::thread::scope(|s| {
        for _ in 0..helpers {
            s.spawn(|| help(&shared, land));
        }
        // Stops the helpers when the body returns or unwinds (the scope waits for them either way).
        struct StopOnDrop<'s>(&'s AtomicBool);
        impl Drop for StopOnDrop<'_> {
            fn drop(&mut self) {
                self.0.store(true, Ordering::Release);
            }
        }
        let _stop = StopOnDrop(&shared.stop);
        body(&Team { shared: &shared, land, helpers })
    })
}

/// Takes chunks of a generation until none is left.
fn take_chunks<F>(work: &Work, land: &F, scratch: &mut Scratch)
where
    F: Fn(&Pivot, &mut Scratch) -> Option<u32>,
{
    loop {
        let start = work.next.fetch_add(CHUNK, Ordering::Relaxed);
        if start >= work.pivots.len() {
            return;
        }
        let end = (start + CHUNK).min(work.pivots.len());
        for i in start..end {
            let k = land(&work.pivots[i], scratch).unwrap_or(NONE);
            work.landed[i].store(k, Ordering::Relaxed);
        }
        work.done.fetch_add(end - start, Ordering::Release);
    }
}

/// A helper's life: wait for a generation, take chunks of it, until the team stops.
fn help<F>(shared: &Shared, land: &F)
where
    F: Fn(&Pivot, &mut Scratch) -> Option<u32>,
{
    let mut scratch = Scratch::default();
    let mut seen = 0;
    let (mut rounds, mut idle_since) = (0u32, Instant::now());
    loop {
        if shared.stop.load(Ordering::Acquire) {
            return;
        }
        let posted = shared.posted.load(Ordering::Acquire);
        if posted == seen {
            rounds = rounds.saturating_add(1);
            if rounds < SPIN_ROUNDS {
                std::hint::spin_loop();
            } else if idle_since.elapsed() < NAP_AFTER {
                std::thread::yield_now();
            } else {
                std::thread::sleep(NAP);
            }
            continue;
        }
        seen = posted;
        if let Ok(work) = shared.work.read() {
            take_chunks(&work, land, &mut scratch);
        }
        (rounds, idle_since) = (0, Instant::now());
    }
}

impl<F> Team<'_, F>
where
    F: Fn(&Pivot, &mut Scratch) -> Option<u32> + Sync,
{
    /// Where the ball lands for one pivot, found by the calling thread alone.
    pub(crate) fn land_alone(&self, pivot: &Pivot, scratch: &mut Scratch) -> Option<u32> {
        (self.land)(pivot, scratch)
    }

    /// Where the ball lands for each pivot, in order; the posting thread takes chunks too.
    pub(crate) fn land_all(&self, pivots: &[Pivot], scratch: &mut Scratch) -> Vec<Option<u32>> {
        if self.helpers == 0 {
            return pivots.iter().map(|p| (self.land)(p, scratch)).collect();
        }
        let n = pivots.len();
        {
            // Helpers still on the last generation hold the lock for reading: this waits for them.
            let mut work = self.shared.work.write().unwrap_or_else(|e| e.into_inner());
            work.pivots.clear();
            work.pivots.extend_from_slice(pivots);
            work.landed.clear();
            work.landed.resize_with(n, || AtomicU32::new(NONE));
            work.next.store(0, Ordering::Relaxed);
            work.done.store(0, Ordering::Relaxed);
        }
        self.shared.posted.fetch_add(1, Ordering::Release);
        let work = self.shared.work.read().unwrap_or_else(|e| e.into_inner());
        take_chunks(&work, self.land, scratch);
        while work.done.load(Ordering::Acquire) < n {
            std::hint::spin_loop();
        }
        work.landed.iter().map(|k| Some(k.load(Ordering::Relaxed)).filter(|&k| k != NONE)).collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_in_the_body_stops_the_helpers() {
        let land = |_: &Pivot, _: &mut Scratch| None;
        let unwound = std::panic::catch_unwind(|| with_team(2, &land, |_| -> usize { panic!("body fails") }));
        assert!(unwound.is_err());
    }

    #[test]
    fn every_pivot_gets_its_own_answer_in_order() {
        // An answer that depends on the pivot alone; some pivots have none.
        let land = |&(a, b, c): &Pivot, _: &mut Scratch| (a % 5 != 0).then_some(a * 3 + b + c);
        for helpers in [0, 1, 3] {
            with_team(helpers, &land, |team| {
                let mut scratch = Scratch::default();
                // Generations of many sizes, a chunk's and not, empty among them.
                for n in [0usize, 1, 7, 8, 9, 300, 0, 1_000, 64] {
                    let pivots: Vec<Pivot> = (0..n as u32).map(|i| (i, 2 * i, n as u32)).collect();
                    let expected: Vec<Option<u32>> = pivots.iter().map(|p| land(p, &mut scratch)).collect();
                    assert_eq!(
                        team.land_all(&pivots, &mut scratch),
                        expected,
                        "{helpers} helpers, {n} pivots"
                    );
                }
            });
        }
    }
}
