//! Photos of a heap → its metric volume, with the library alone: what `heapscan volume` does, in a program a
//! user can copy.
//!
//! ```sh
//! cargo run --release -p heapscan-pipelines --example photos_to_volume -- PHOTOS_DIR OUT_DIR [MARKER_SIDE_M]
//! ```
//!
//! Without a folder of photos, `heapscan fixtures heap --out /tmp/heap --seed 7` makes one (`/tmp/heap/images`,
//! with a 0.25 m marker).

use std::path::PathBuf;

use heapscan_pipelines::Error;
use heapscan_pipelines::progress::Progress;
use heapscan_pipelines::volume::{VolumeOptions, measure_heap};

/// Prints each stage as it begins.
struct Stages;

impl Progress for Stages {
    fn begin(&self, what: &str, _total: Option<u64>) {
        eprintln!("{what} ...");
    }
}

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let (Some(photos), Some(out)) = (args.next().map(PathBuf::from), args.next().map(PathBuf::from)) else {
        anyhow::bail!("usage: photos_to_volume PHOTOS_DIR OUT_DIR [MARKER_SIDE_M]");
    };
    let marker_size_m = args.next().map(|s| s.parse::<f64>()).transpose()?;
    let options = VolumeOptions { marker_size_m, ..VolumeOptions::default() };
    let m = match measure_heap(&photos, &options, &Stages) {
        Ok(m) => m,
        // The errors a person can act on.
        Err(Error::WeakCapture { capture, .. }) => {
            anyhow::bail!(
                "retake the photos: {} ({:?} did not register)",
                capture.advice(),
                capture.unregistered
            )
        }
        Err(e) => return Err(e.into()),
    };
    m.write(&out)?;
    let r = &m.report;
    let i = r.uncertainty.interval_m3;
    println!(
        "{}: {:.3} m³, 95 % between {:.3} and {:.3} (scale from {})",
        r.id, r.volume_m3, i.low, i.high, r.scale_source
    );
    for a in &r.advice {
        println!("  - {a}");
    }
    println!("report, sheet and meshes in {}", out.display());
    Ok(())
}
