use super::*;

fn sample(n: usize, organized: bool) -> PointCloud {
    let positions: Vec<Point3<f32>> = (0..n)
        .map(|i| {
            let t = i as f32 * 0.37;
            if organized && i % 5 == 3 {
                Point3::new(f32::NAN, f32::NAN, f32::NAN)
            } else {
                Point3::new(t.sin() * 1.25, t.cos() * -0.5, 0.75 + t * 1e-3)
            }
        })
        .collect();
    PointCloud {
        colors: Some((0..n).map(|i| [(i * 7) as u8, (i * 13 + 1) as u8, 255 - i as u8]).collect()),
        normals: Some((0..n).map(|i| Vector3::new(0.0, (i as f32).sin(), (i as f32).cos())).collect()),
        labels: Some((0..n).map(|i| (i % 4) as u32 * 1000).collect()),
        organized: organized.then_some((5, (n / 5) as u32)),
        positions,
    }
}

/// Equality that treats NaN positions as equal to each other.
fn same(a: &PointCloud, b: &PointCloud) -> bool {
    let pos = a.positions.len() == b.positions.len()
        && a.positions.iter().zip(&b.positions).all(|(p, q)| {
            p.coords.iter().zip(q.coords.iter()).all(|(x, y)| x == y || (x.is_nan() && y.is_nan()))
        });
    pos && a.colors == b.colors
        && a.normals == b.normals
        && a.labels == b.labels
        && a.organized == b.organized
}

#[test]
fn round_trips_in_every_format() -> Result<()> {
    let dir = tempfile::tempdir().expect("tempdir");
    for (name, format) in [
        ("a.ply", CloudFormat::PlyAscii),
        ("b.ply", CloudFormat::PlyBinary),
        ("c.pcd", CloudFormat::PcdAscii),
        ("d.pcd", CloudFormat::PcdBinary),
    ] {
        let p = dir.path().join(name);
        let c = PointCloud { organized: None, ..sample(40, false) };
        c.write(&p, format)?;
        let back = PointCloud::read(&p)?;
        assert!(same(&back, &c), "{name}");
    }
    Ok(())
}

#[test]
fn organized_pcd_keeps_shape_and_nans() -> Result<()> {
    let dir = tempfile::tempdir().expect("tempdir");
    for (name, format) in [("o.pcd", CloudFormat::PcdBinary), ("oa.pcd", CloudFormat::PcdAscii)] {
        let p = dir.path().join(name);
        let c = sample(20, true);
        assert!(!c.is_dense());
        c.write(&p, format)?;
        let back = PointCloud::read(&p)?;
        assert!(same(&back, &c), "{name}");
        assert_eq!(back.organized, Some((5, 4)));
        assert!(back.check_finite("cloud").is_err());
    }
    Ok(())
}

#[test]
fn reads_float_colours_and_big_endian_ply() -> Result<()> {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("f.ply");
    std::fs::write(
        &p,
        "ply\nformat ascii 1.0\nelement vertex 2\nproperty double x\nproperty double y\nproperty double z\n\
         property float red\nproperty float green\nproperty float blue\nend_header\n0 0 1 1 0.5 0\n1 2 3 0 0 1\n",
    )
    .expect("write");
    let c = PointCloud::read(&p)?;
    assert_eq!(c.colors, Some(vec![[255, 128, 0], [0, 0, 255]]));
    let mut bytes = b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    for v in [1.5f32, -2.0, 3.25] {
        bytes.extend_from_slice(&v.to_be_bytes());
    }
    let p = dir.path().join("be.ply");
    std::fs::write(&p, bytes).expect("write");
    assert_eq!(PointCloud::read(&p)?.positions, vec![Point3::new(1.5, -2.0, 3.25)]);
    Ok(())
}

fn expect_malformed(dir: &Path, name: &str, bytes: &[u8], needle: &str) {
    let p = dir.join(name);
    std::fs::write(&p, bytes).expect("write");
    let err = PointCloud::read(&p).expect_err(name).to_string();
    assert!(err.contains(name), "error names the file: {err}");
    assert!(err.contains(needle), "{name}: expected {needle:?} in {err}");
}

#[test]
fn ply_reader_rejects_malformed_files() -> Result<()> {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = dir.path().join("good.ply");
    sample(10, false).write(&good, CloudFormat::PlyBinary)?;
    let bytes = std::fs::read(&good).expect("read");
    expect_malformed(dir.path(), "cut.ply", &bytes[..bytes.len() - 7], "truncated");
    let mut extra = bytes.clone();
    extra.extend_from_slice(b"junk");
    expect_malformed(dir.path(), "extra.ply", &extra, "bytes after");
    expect_malformed(dir.path(), "pcd_as.ply", b"# .PCD v0.7\nVERSION 0.7\n", "not a PLY");
    expect_malformed(
        dir.path(),
        "nox.ply",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float y\nproperty float z\nend_header\n1 2\n",
        "x, y, z",
    );
    expect_malformed(
        dir.path(),
        "short.ply",
        b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 2 3\n4 5 6\n",
        "truncated",
    );
    expect_malformed(
        dir.path(),
        "word.ply",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n1 two 3\n",
        "bad number",
    );
    expect_malformed(
        dir.path(),
        "type.ply",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n1\n",
        "unknown type",
    );
    expect_malformed(
        dir.path(),
        "huge.ply",
        b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999999\nproperty float x\nend_header\n",
        "more than the file can hold",
    );
    expect_malformed(
        dir.path(),
        "halfnormals.ply",
        b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty float nx\nend_header\n1 2 3 4\n",
        "nx, ny, nz",
    );
    expect_malformed(dir.path(), "noend.ply", b"ply\nformat ascii 1.0\nelement vertex 1\n", "end_header");
    expect_malformed(dir.path(), "cloud.xyz", b"1 2 3\n", ".ply or .pcd");
    Ok(())
}

#[test]
fn pcd_reader_rejects_malformed_files() -> Result<()> {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = dir.path().join("good.pcd");
    sample(10, false).write(&good, CloudFormat::PcdBinary)?;
    let bytes = std::fs::read(&good).expect("read");
    expect_malformed(dir.path(), "cut.pcd", &bytes[..bytes.len() - 3], "truncated");
    let head = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n";
    let huge = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\n";
    let cases: [(&str, String, &str); 11] = [
        // Found by the pcd_cloud fuzz target: a field of COUNT 0 has no column to read x from.
        (
            "count0.pcd",
            format!("{huge}COUNT 0 1 1\nWIDTH 2\nPOINTS 2\nDATA binary\n{}", "\0".repeat(16)),
            "COUNT 0",
        ),
        // Sizes from the header that no allocation may follow: a COUNT of four billion on a 24-byte body,
        // a COUNT within the limit that the body cannot hold, WIDTH × HEIGHT that overflows.
        (
            "count.pcd",
            format!("{huge}COUNT 1 1 4000000000\nWIDTH 2\nPOINTS 2\nDATA binary\n{}", "\0".repeat(24)),
            "COUNT 4000000000",
        ),
        (
            "values.pcd",
            format!("{huge}COUNT 1 1 60000\nWIDTH 2\nPOINTS 2\nDATA binary\n{}", "\0".repeat(24)),
            "cannot fit",
        ),
        (
            "overflow.pcd",
            format!("{head}WIDTH 18446744073709551615\nHEIGHT 2\nDATA ascii\n1 2 3\n"),
            "overflows",
        ),
        ("points.pcd", format!("{head}WIDTH 3\nHEIGHT 1\nPOINTS 4\nDATA ascii\n1 2 3\n"), "POINTS 4"),
        ("ascii.pcd", format!("{head}WIDTH 2\nHEIGHT 1\nPOINTS 2\nDATA ascii\n1 2 3\n4 5\n"), "too few"),
        ("word.pcd", format!("{head}WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA ascii\n1 b 3\n"), "bad number"),
        (
            "lzf.pcd",
            format!("{head}WIDTH 1\nHEIGHT 1\nPOINTS 1\nDATA binary_compressed\n"),
            "binary_compressed",
        ),
        (
            "sizes.pcd",
            "VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n"
                .to_string(),
            "SIZE 2",
        ),
        (
            "f2.pcd",
            "VERSION 0.7\nFIELDS x y z\nSIZE 2 4 4\nTYPE F F F\nWIDTH 1\nPOINTS 1\nDATA ascii\n1 2 3\n"
                .to_string(),
            "not a PCD type",
        ),
        ("ply_as.pcd", "ply\nformat ascii 1.0\nend_header\n".to_string(), "cannot parse"),
    ];
    for (name, text, needle) in cases {
        expect_malformed(dir.path(), name, text.as_bytes(), needle);
    }
    Ok(())
}

#[test]
fn writer_refuses_inconsistent_cloud() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut c = sample(10, false);
    c.labels = Some(vec![1, 2]);
    assert!(c.write(&dir.path().join("x.ply"), CloudFormat::PlyBinary).is_err());
    assert!(!dir.path().join("x.ply").exists());
}
