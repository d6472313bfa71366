//! The PCL point cloud data format (`.pcd`, version 0.7): ASCII and binary bodies.
//!
//! `binary_compressed` (LZF) bodies are refused with a clear error. Each field is read into one `f64` column
//! per component (`COUNT`), so clouds map the fields they know (`x y z`, `rgb`/`rgba`, `normal_*`, `label`).

use std::io::Write;

/// How the body of a PCD file is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PcdEncoding {
    /// One point per line, whitespace-separated.
    Ascii,
    /// Packed little-endian records, one per point.
    Binary,
}

/// One field of a PCD file.
#[derive(Debug, Clone, PartialEq)]
pub struct PcdField {
    /// Field name (`x`, `rgb`, `normal_x`, ...).
    pub name: String,
    /// Bytes per component: 1, 2, 4 or 8.
    pub size: usize,
    /// `I` signed, `U` unsigned, `F` float.
    pub kind: char,
    /// Components per point.
    pub count: usize,
    /// `count` columns of one value per point.
    pub columns: Vec<Vec<f64>>,
}

/// A parsed PCD file.
#[derive(Debug, Clone, PartialEq)]
pub struct PcdData {
    /// Points per row (the whole cloud for an unorganized one).
    pub width: usize,
    /// Rows (1 for an unorganized cloud).
    pub height: usize,
    /// The fields.
    pub fields: Vec<PcdField>,
    /// Body encoding.
    pub encoding: PcdEncoding,
}

impl PcdData {
    /// The field called `name`.
    pub fn field(&self, name: &str) -> Option<&PcdField> {
        self.fields.iter().find(|f| f.name == name)
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.width * self.height
    }

    /// Whether the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

fn decode(kind: char, size: usize, b: &[u8]) -> f64 {
    let mut a8 = [0u8; 8];
    a8[..size].copy_from_slice(&b[..size]);
    match (kind, size) {
        ('I', 1) => b[0] as i8 as f64,
        ('I', 2) => i16::from_le_bytes([b[0], b[1]]) as f64,
        ('I', 4) => i32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        ('I', 8) => i64::from_le_bytes(a8) as f64,
        ('U', 1) => b[0] as f64,
        ('U', 2) => u16::from_le_bytes([b[0], b[1]]) as f64,
        ('U', 4) => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        ('U', 8) => u64::from_le_bytes(a8) as f64,
        ('F', 4) => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        _ => f64::from_le_bytes(a8),
    }
}

/// Parses a PCD file's bytes; the error is a sentence that the caller prefixes with the file name.
///
/// # Errors
/// Largest `COUNT` of one field (PCL's largest descriptor, VFH, has 308).
pub const MAX_FIELD_COUNT: usize = 65_536;

/// A description of the first fault: unknown header line, inconsistent counts, truncated body, bad numbers.
pub fn parse(bytes: &[u8]) -> Result<PcdData, String> {
    let mut pos = 0usize;
    let mut names: Vec<String> = Vec::new();
    let (mut sizes, mut kinds, mut counts) = (Vec::new(), Vec::new(), Vec::new());
    let (mut width, mut height, mut points) = (None, None, None);
    let mut encoding = None;
    let mut lineno = 0;
    while encoding.is_none() {
        let rest = &bytes[pos..];
        let nl = rest.iter().position(|&b| b == b'\n').ok_or("header ends before its DATA line")?;
        let line = std::str::from_utf8(&rest[..nl]).map_err(|_| "header is not ASCII text")?.trim();
        pos += nl + 1;
        lineno += 1;
        let toks: Vec<&str> = line.split_whitespace().collect();
        let at = format!("header line {lineno}");
        let nums = |t: &[&str]| -> Result<Vec<usize>, String> {
            t.iter().map(|s| s.parse::<usize>().map_err(|_| format!("{at}: bad number {s:?}"))).collect()
        };
        match toks.split_first() {
            None => {}
            Some((k, _)) if k.starts_with('#') => {}
            Some((&"VERSION", _)) => {}
            Some((&"FIELDS", rest)) => names = rest.iter().map(|s| s.to_string()).collect(),
            Some((&"SIZE", rest)) => sizes = nums(rest)?,
            Some((&"TYPE", rest)) => {
                kinds = rest
                    .iter()
                    .map(|s| match *s {
                        "I" | "U" | "F" => Ok(s.chars().next().unwrap_or('F')),
                        other => Err(format!("{at}: unknown TYPE {other:?}")),
                    })
                    .collect::<Result<_, _>>()?
            }
            Some((&"COUNT", rest)) => counts = nums(rest)?,
            Some((&"WIDTH", [w])) => width = Some(nums(&[w])?[0]),
            Some((&"HEIGHT", [h])) => height = Some(nums(&[h])?[0]),
            Some((&"POINTS", [p])) => points = Some(nums(&[p])?[0]),
            Some((&"VIEWPOINT", _)) => {}
            Some((&"DATA", [d])) => {
                encoding = Some(match *d {
                    "ascii" => PcdEncoding::Ascii,
                    "binary" => PcdEncoding::Binary,
                    "binary_compressed" => {
                        return Err(
                            "DATA binary_compressed (LZF) is not supported; save as binary or ascii".into()
                        );
                    }
                    other => return Err(format!("{at}: unknown DATA {other:?}")),
                })
            }
            _ => return Err(format!("{at}: cannot parse {line:?}")),
        }
    }
    if names.is_empty() {
        return Err("header has no FIELDS".into());
    }
    if counts.is_empty() {
        counts = vec![1; names.len()];
    }
    if sizes.len() != names.len() || kinds.len() != names.len() || counts.len() != names.len() {
        return Err(format!(
            "FIELDS has {} entries but SIZE {}, TYPE {}, COUNT {}",
            names.len(),
            sizes.len(),
            kinds.len(),
            counts.len()
        ));
    }
    let width = width.ok_or("header has no WIDTH")?;
    let height = height.unwrap_or(1);
    let n = width.checked_mul(height).ok_or("WIDTH x HEIGHT overflows")?;
    if let Some(p) = points
        && p != n
    {
        return Err(format!("POINTS {p} differs from WIDTH x HEIGHT = {width} x {height}"));
    }
    let encoding = encoding.ok_or("header has no DATA line")?;
    let body = &bytes[pos..];
    // Sizes from the header are bounded before anything is allocated from them: each field's COUNT by a
    // documented limit, and all values together by what the body can hold (a byte per value at least).
    if let Some((i, &c)) = counts.iter().enumerate().find(|&(_, &c)| c == 0 || c > MAX_FIELD_COUNT) {
        return Err(format!(
            "field {}: COUNT {c} is outside the 1..={MAX_FIELD_COUNT} this reader accepts",
            names[i]
        ));
    }
    let values = counts.iter().sum::<usize>().checked_mul(n);
    if values.is_none_or(|v| v > body.len()) {
        return Err(format!(
            "truncated: {n} points of {} values each cannot fit in a body of {} bytes",
            counts.iter().sum::<usize>(),
            body.len()
        ));
    }
    let mut fields = Vec::with_capacity(names.len());
    for (i, name) in names.into_iter().enumerate() {
        let (size, kind) = (sizes[i], kinds[i]);
        let valid = matches!((kind, size), ('I' | 'U', 1 | 2 | 4 | 8) | ('F', 4 | 8));
        if !valid {
            return Err(format!("field {name}: TYPE {kind} with SIZE {size} is not a PCD type"));
        }
        fields.push(PcdField { name, size, kind, count: counts[i], columns: vec![Vec::new(); counts[i]] });
    }
    let record: usize = fields.iter().map(|f| f.size * f.count).sum();
    if encoding == PcdEncoding::Binary && body.len() < record.saturating_mul(n) {
        return Err(format!(
            "truncated: binary body holds {} bytes, {n} points need {}",
            body.len(),
            record * n
        ));
    }
    if encoding == PcdEncoding::Ascii && n > body.len() {
        return Err(format!("truncated: {n} points claimed, body has {} bytes", body.len()));
    }
    for f in &mut fields {
        for c in &mut f.columns {
            c.reserve(n);
        }
    }
    match encoding {
        PcdEncoding::Binary => {
            let mut at = 0;
            for _ in 0..n {
                for f in &mut fields {
                    for c in &mut f.columns {
                        c.push(decode(f.kind, f.size, &body[at..]));
                        at += f.size;
                    }
                }
            }
        }
        PcdEncoding::Ascii => {
            let text = std::str::from_utf8(body).map_err(|_| "ASCII body is not text")?;
            let mut lines = text.lines().filter(|l| !l.trim().is_empty());
            for point in 0..n {
                let line =
                    lines.next().ok_or_else(|| format!("truncated: {n} points claimed, {point} found"))?;
                let mut toks = line.split_ascii_whitespace();
                for f in &mut fields {
                    for c in &mut f.columns {
                        let t = toks
                            .next()
                            .ok_or_else(|| format!("point {point}: too few values for {}", f.name))?;
                        let v = if f.kind == 'F' && f.size == 4 {
                            t.parse::<f32>().map(f64::from).ok()
                        } else {
                            t.parse::<f64>().ok()
                        };
                        let v = v.or_else(|| t.eq_ignore_ascii_case("nan").then_some(f64::NAN));
                        c.push(v.ok_or_else(|| format!("point {point}: bad number {t:?} in {}", f.name))?);
                    }
                }
                if toks.next().is_some() {
                    return Err(format!("point {point}: more values than the FIELDS declare"));
                }
            }
        }
    }
    Ok(PcdData { width, height, fields, encoding })
}

/// Writes a PCD file. Float fields of size 4 whose bits matter (`rgb`) are written exactly in both encodings.
///
/// # Errors
/// What the writer returns.
pub fn write(w: &mut dyn Write, data: &PcdData) -> std::io::Result<()> {
    let list = |f: &dyn Fn(&PcdField) -> String| data.fields.iter().map(f).collect::<Vec<_>>().join(" ");
    writeln!(w, "# .PCD v0.7 - Point Cloud Data file format, written by heapscan")?;
    writeln!(w, "VERSION 0.7")?;
    writeln!(w, "FIELDS {}", list(&|f| f.name.clone()))?;
    writeln!(w, "SIZE {}", list(&|f| f.size.to_string()))?;
    writeln!(w, "TYPE {}", list(&|f| f.kind.to_string()))?;
    writeln!(w, "COUNT {}", list(&|f| f.count.to_string()))?;
    writeln!(
        w,
        "WIDTH {}\nHEIGHT {}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {}",
        data.width,
        data.height,
        data.len()
    )?;
    let ascii = data.encoding == PcdEncoding::Ascii;
    writeln!(w, "DATA {}", if ascii { "ascii" } else { "binary" })?;
    for i in 0..data.len() {
        let mut first = true;
        for f in &data.fields {
            for c in &f.columns {
                let v = c[i];
                if ascii {
                    if !first {
                        w.write_all(b" ")?;
                    }
                    first = false;
                    match (f.kind, f.size) {
                        ('F', 4) if v.is_nan() => write!(w, "nan")?,
                        ('F', 4) => write!(w, "{:e}", v as f32)?,
                        ('F', _) if v.is_nan() => write!(w, "nan")?,
                        ('F', _) => write!(w, "{v:e}")?,
                        _ => write!(w, "{}", v as i64)?,
                    }
                } else {
                    match (f.kind, f.size) {
                        ('I', 1) => w.write_all(&(v as i8).to_le_bytes())?,
                        ('I', 2) => w.write_all(&(v as i16).to_le_bytes())?,
                        ('I', 4) => w.write_all(&(v as i32).to_le_bytes())?,
                        ('I', _) => w.write_all(&(v as i64).to_le_bytes())?,
                        ('U', 1) => w.write_all(&(v as u8).to_le_bytes())?,
                        ('U', 2) => w.write_all(&(v as u16).to_le_bytes())?,
                        ('U', 4) => w.write_all(&(v as u32).to_le_bytes())?,
                        ('U', _) => w.write_all(&(v as u64).to_le_bytes())?,
                        ('F', 4) => w.write_all(&(v as f32).to_le_bytes())?,
                        _ => w.write_all(&v.to_le_bytes())?,
                    }
                }
            }
        }
        if ascii {
            w.write_all(b"\n")?;
        }
    }
    Ok(())
}
