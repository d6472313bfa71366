//! Prints the light, even quadrilaterals (sheet or card candidates) found in photos, with their corners and
//! side ratio: `cargo run --release -p heapscan-sfm --example find_sheets -- IMG...`
#![allow(clippy::expect_used, clippy::unwrap_used)]

fn main() -> Result<(), Box<dyn std::error::Error>> {
    for path in std::env::args().skip(1) {
        let photo = heapscan_sfm::photo::Photo::read(std::path::Path::new(&path))?;
        let found = heapscan_sfm::sheet::detect_light_quads(&photo.gray, photo.width, photo.height)?;
        println!("{path} ({} × {}): {} quadrilateral(s)", photo.width, photo.height, found.len());
        for q in found {
            let side = |a: usize, b: usize| (q[a] - q[b]).norm();
            let (s0, s1) = ((side(0, 1) + side(2, 3)) / 2.0, (side(1, 2) + side(3, 0)) / 2.0);
            let c: Vec<String> = q.iter().map(|p| format!("({:.1}, {:.1})", p.x, p.y)).collect();
            println!(
                "  corners {}  sides {:.1} × {:.1} px (ratio {:.3})",
                c.join(" "),
                s0,
                s1,
                s0.max(s1) / s0.min(s1)
            );
        }
    }
    Ok(())
}
