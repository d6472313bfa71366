//! Prints the square markers found in photos: `cargo run --release -p heapscan-sfm --example find_markers -- IMG...`
#![allow(clippy::expect_used, clippy::unwrap_used)]

fn main() -> Result<(), Box<dyn std::error::Error>> {
    for path in std::env::args().skip(1) {
        let photo = heapscan_sfm::photo::Photo::read(std::path::Path::new(&path))?;
        let found = heapscan_sfm::marker::detect_markers(&photo.gray, photo.width, photo.height)?;
        println!("{path}: {} marker(s)", found.len());
        for m in found {
            let c: Vec<String> = m.corners.iter().map(|p| format!("({:.1}, {:.1})", p.x, p.y)).collect();
            println!("  code {:#06x} corners {}", m.code, c.join(" "));
        }
    }
    Ok(())
}
