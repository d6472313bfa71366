//! Progress bars on stderr (hidden when stderr is not a terminal), and the pipelines' progress drawn with them.

use std::sync::Mutex;

use heapscan_pipelines::progress::Progress;
use indicatif::{ProgressBar, ProgressStyle};

/// A bar of `len` steps labelled `what`.
pub fn bar(len: u64, what: &str) -> ProgressBar {
    let pb = ProgressBar::new(len);
    let style = ProgressStyle::with_template("{msg:>12} [{bar:30}] {pos}/{len} {elapsed_precise} eta {eta}")
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> ");
    pb.set_style(style);
    pb.set_message(what.to_string());
    pb
}

/// A spinner for work without countable steps, labelled `what`.
pub fn spinner(what: &str) -> ProgressBar {
    let pb = ProgressBar::new_spinner();
    let style = ProgressStyle::with_template("{spinner} {msg} {elapsed_precise}")
        .unwrap_or_else(|_| ProgressStyle::default_spinner());
    pb.set_style(style);
    pb.set_message(what.to_string());
    pb.enable_steady_tick(std::time::Duration::from_millis(120));
    pb
}

/// A pipeline's stages as bars (countable) or spinners; warnings printed above them.
#[derive(Default)]
pub struct Bars {
    current: Mutex<Vec<ProgressBar>>,
}

impl Bars {
    fn top(&self) -> Option<ProgressBar> {
        self.current.lock().ok().and_then(|s| s.last().cloned())
    }
}

impl Progress for Bars {
    fn begin(&self, what: &str, total: Option<u64>) {
        let pb = match total {
            Some(n) => bar(n, what),
            None => spinner(what),
        };
        if let Ok(mut s) = self.current.lock() {
            s.push(pb);
        }
    }

    fn advance(&self, done: u64) {
        if let Some(pb) = self.top() {
            pb.set_position(done);
        }
    }

    fn end(&self) {
        if let Some(pb) = self.current.lock().ok().and_then(|mut s| s.pop()) {
            pb.finish_and_clear();
        }
    }

    fn warn(&self, message: &str) {
        match self.top() {
            Some(pb) => pb.suspend(|| eprintln!("warning: {message}")),
            None => eprintln!("warning: {message}"),
        }
    }
}
