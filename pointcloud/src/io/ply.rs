//! The PLY format (ASCII, binary little- and big-endian), element by element, property by property.
//!
//! Readers parse the header into [`PlyElement`]s and read every scalar property into an `f64` column and every
//! list property into offsets and values, so clouds and meshes map the columns they know and ignore the rest.

use std::io::Write;

/// How the body of a PLY file is encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    /// Whitespace-separated text.
    Ascii,
    /// Packed little-endian binary (what Open3D, MeshLab and CloudCompare write by default).
    BinaryLittleEndian,
    /// Packed big-endian binary (read only).
    BinaryBigEndian,
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyType {
    /// int8
    I8,
    /// uint8
    U8,
    /// int16
    I16,
    /// uint16
    U16,
    /// int32
    I32,
    /// uint32
    U32,
    /// float32
    F32,
    /// float64
    F64,
}

impl PlyType {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    /// The name written in headers.
    pub fn name(self) -> &'static str {
        match self {
            Self::I8 => "char",
            Self::U8 => "uchar",
            Self::I16 => "short",
            Self::U16 => "ushort",
            Self::I32 => "int",
            Self::U32 => "uint",
            Self::F32 => "float",
            Self::F64 => "double",
        }
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn is_integer(self) -> bool {
        !matches!(self, Self::F32 | Self::F64)
    }

    fn decode(self, b: &[u8], big: bool) -> f64 {
        macro_rules! get {
            ($t:ty, $n:expr) => {{
                let mut a = [0u8; $n];
                a.copy_from_slice(&b[..$n]);
                (if big { <$t>::from_be_bytes(a) } else { <$t>::from_le_bytes(a) }) as f64
            }};
        }
        match self {
            Self::I8 => b[0] as i8 as f64,
            Self::U8 => b[0] as f64,
            Self::I16 => get!(i16, 2),
            Self::U16 => get!(u16, 2),
            Self::I32 => get!(i32, 4),
            Self::U32 => get!(u32, 4),
            Self::F32 => get!(f32, 4),
            Self::F64 => get!(f64, 8),
        }
    }
}

/// One property of an element: a scalar column or a list.
#[derive(Debug, Clone, PartialEq)]
pub enum PlyProperty {
    /// A scalar per item.
    Scalar {
        /// Property name.
        name: String,
        /// Stored type.
        ty: PlyType,
        /// One value per item.
        values: Vec<f64>,
    },
    /// A list per item.
    List {
        /// Property name.
        name: String,
        /// Type of the length.
        len_ty: PlyType,
        /// Type of the entries.
        ty: PlyType,
        /// Start of item `i`'s entries in `values`; `offsets.len()` is items + 1.
        offsets: Vec<usize>,
        /// All entries.
        values: Vec<f64>,
    },
}

impl PlyProperty {
    /// The property's name.
    pub fn name(&self) -> &str {
        match self {
            Self::Scalar { name, .. } | Self::List { name, .. } => name,
        }
    }
}

/// One element (`vertex`, `face`, ...) with its properties.
#[derive(Debug, Clone, PartialEq)]
pub struct PlyElement {
    /// Element name.
    pub name: String,
    /// Number of items.
    pub count: usize,
    /// The properties, in file order.
    pub properties: Vec<PlyProperty>,
}

impl PlyElement {
    /// The scalar column called `name`, with its type.
    pub fn scalar(&self, name: &str) -> Option<(&[f64], PlyType)> {
        self.properties.iter().find_map(|p| match p {
            PlyProperty::Scalar { name: n, ty, values } if n == name => Some((values.as_slice(), *ty)),
            _ => None,
        })
    }

    /// The list property called `name`: offsets and values.
    pub fn list(&self, name: &str) -> Option<(&[usize], &[f64])> {
        self.properties.iter().find_map(|p| match p {
            PlyProperty::List { name: n, offsets, values, .. } if n == name => {
                Some((offsets.as_slice(), values.as_slice()))
            }
            _ => None,
        })
    }
}

/// A parsed PLY file.
#[derive(Debug, Clone, PartialEq)]
pub struct PlyData {
    /// Body encoding.
    pub encoding: PlyEncoding,
    /// Elements in file order.
    pub elements: Vec<PlyElement>,
}

impl PlyData {
    /// The element called `name`.
    pub fn element(&self, name: &str) -> Option<&PlyElement> {
        self.elements.iter().find(|e| e.name == name)
    }
}

/// Upper bound on items claimed by a header, so a corrupt count fails cleanly instead of exhausting memory.
const MAX_ITEMS_PER_BYTE: usize = 1;

/// Parses a PLY file's bytes; the error is a sentence that the caller prefixes with the file name.
///
/// # Errors
/// A description of the first fault: bad magic, unknown format or type, truncated body, bad numbers.
pub fn parse(bytes: &[u8]) -> Result<PlyData, String> {
    if !bytes.starts_with(b"ply\n") && !bytes.starts_with(b"ply\r\n") {
        return Err("not a PLY file (does not start with \"ply\")".into());
    }
    let end = find_subslice(bytes, b"end_header").ok_or("header has no end_header line")?;
    let mut body_start = end + b"end_header".len();
    if bytes.get(body_start) == Some(&b'\r') {
        body_start += 1;
    }
    if bytes.get(body_start) == Some(&b'\n') {
        body_start += 1;
    } else if body_start < bytes.len() {
        return Err("end_header is not followed by a newline".into());
    }
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| "header is not ASCII text")?;
    let mut encoding = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    for (lineno, line) in header.lines().enumerate().skip(1) {
        let toks: Vec<&str> = line.split_whitespace().collect();
        let at = || format!("header line {}", lineno + 1);
        match toks.as_slice() {
            [] | ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, version] => {
                if *version != "1.0" {
                    return Err(format!("{}: format version {version} (only 1.0 exists)", at()));
                }
                encoding = Some(match *f {
                    "ascii" => PlyEncoding::Ascii,
                    "binary_little_endian" => PlyEncoding::BinaryLittleEndian,
                    "binary_big_endian" => PlyEncoding::BinaryBigEndian,
                    other => return Err(format!("{}: unknown format {other:?}", at())),
                });
            }
            ["element", name, count] => {
                let count: usize =
                    count.parse().map_err(|_| format!("{}: bad element count {count:?}", at()))?;
                if count > bytes.len().saturating_mul(MAX_ITEMS_PER_BYTE) + 1 {
                    return Err(format!(
                        "{}: element {name} claims {count} items, more than the file can hold",
                        at()
                    ));
                }
                elements.push(PlyElement { name: name.to_string(), count, properties: Vec::new() });
            }
            ["property", "list", len_ty, ty, name] => {
                let el =
                    elements.last_mut().ok_or_else(|| format!("{}: property before any element", at()))?;
                let len_ty =
                    PlyType::parse(len_ty).ok_or_else(|| format!("{}: unknown type {len_ty:?}", at()))?;
                let ty = PlyType::parse(ty).ok_or_else(|| format!("{}: unknown type {ty:?}", at()))?;
                if !len_ty.is_integer() {
                    return Err(format!("{}: list length type must be an integer", at()));
                }
                el.properties.push(PlyProperty::List {
                    name: name.to_string(),
                    len_ty,
                    ty,
                    offsets: vec![0],
                    values: Vec::new(),
                });
            }
            ["property", ty, name] => {
                let el =
                    elements.last_mut().ok_or_else(|| format!("{}: property before any element", at()))?;
                let ty = PlyType::parse(ty).ok_or_else(|| format!("{}: unknown type {ty:?}", at()))?;
                el.properties.push(PlyProperty::Scalar { name: name.to_string(), ty, values: Vec::new() });
            }
            _ => return Err(format!("{}: cannot parse {line:?}", at())),
        }
    }
    let encoding = encoding.ok_or("header has no format line")?;
    let body = &bytes[body_start..];
    match encoding {
        PlyEncoding::Ascii => read_ascii(body, &mut elements)?,
        PlyEncoding::BinaryLittleEndian => read_binary(body, &mut elements, false)?,
        PlyEncoding::BinaryBigEndian => read_binary(body, &mut elements, true)?,
    }
    Ok(PlyData { encoding, elements })
}

fn find_subslice(hay: &[u8], needle: &[u8]) -> Option<usize> {
    hay.windows(needle.len()).position(|w| w == needle)
}

fn read_ascii(body: &[u8], elements: &mut [PlyElement]) -> Result<(), String> {
    let text = std::str::from_utf8(body).map_err(|_| "ASCII body is not text")?;
    let mut toks = text.split_ascii_whitespace();
    let mut next = |what: &str, item: usize, ty: PlyType| -> Result<f64, String> {
        let t = toks.next().ok_or_else(|| format!("truncated: file ends in {what} of item {item}"))?;
        let v: f64 = t.parse().map_err(|_| format!("bad number {t:?} in {what} of item {item}"))?;
        if ty.is_integer() && v.fract() != 0.0 {
            return Err(format!("{what} of item {item} is an integer property but reads {t:?}"));
        }
        Ok(v)
    };
    for el in elements.iter_mut() {
        for item in 0..el.count {
            for p in el.properties.iter_mut() {
                match p {
                    PlyProperty::Scalar { name, ty, values } => values.push(next(name, item, *ty)?),
                    PlyProperty::List { name, len_ty, ty, offsets, values } => {
                        let n = next(name, item, *len_ty)?;
                        if n < 0.0 {
                            return Err(format!("negative list length in {name} of item {item}"));
                        }
                        for _ in 0..n as usize {
                            values.push(next(name, item, *ty)?);
                        }
                        offsets.push(values.len());
                    }
                }
            }
        }
    }
    Ok(())
}

fn read_binary(body: &[u8], elements: &mut [PlyElement], big: bool) -> Result<(), String> {
    let mut pos = 0usize;
    let take = |pos: &mut usize, n: usize, what: &str, item: usize| -> Result<usize, String> {
        if *pos + n > body.len() {
            return Err(format!("truncated: file ends in {what} of item {item}"));
        }
        let at = *pos;
        *pos += n;
        Ok(at)
    };
    for el in elements.iter_mut() {
        for p in el.properties.iter_mut() {
            if let PlyProperty::Scalar { values, .. } = p {
                values.reserve(el.count);
            }
        }
        for item in 0..el.count {
            for p in el.properties.iter_mut() {
                match p {
                    PlyProperty::Scalar { name, ty, values } => {
                        let at = take(&mut pos, ty.size(), name, item)?;
                        values.push(ty.decode(&body[at..], big));
                    }
                    PlyProperty::List { name, len_ty, ty, offsets, values } => {
                        let at = take(&mut pos, len_ty.size(), name, item)?;
                        let n = len_ty.decode(&body[at..], big);
                        if n < 0.0 {
                            return Err(format!("negative list length in {name} of item {item}"));
                        }
                        for _ in 0..n as usize {
                            let at = take(&mut pos, ty.size(), name, item)?;
                            values.push(ty.decode(&body[at..], big));
                        }
                        offsets.push(values.len());
                    }
                }
            }
        }
    }
    if pos != body.len() {
        return Err(format!("{} bytes after the last element", body.len() - pos));
    }
    Ok(())
}

/// A column to write: its name, type and one value per item.
pub enum PlyColumn<'a> {
    /// A scalar column.
    Scalar(&'a str, PlyType, Vec<f64>),
    /// A list column (e.g. `vertex_indices`), with `uchar` lengths.
    List(&'a str, PlyType, Vec<Vec<f64>>),
}

/// An element to write.
pub struct PlyOutElement<'a> {
    /// Element name.
    pub name: &'a str,
    /// Number of items.
    pub count: usize,
    /// Columns, each with `count` entries.
    pub columns: Vec<PlyColumn<'a>>,
}

fn write_value(w: &mut dyn Write, ty: PlyType, v: f64, ascii: bool) -> std::io::Result<()> {
    if ascii {
        return match ty {
            PlyType::F32 => write!(w, "{}", v as f32),
            PlyType::F64 => write!(w, "{v}"),
            _ => write!(w, "{}", v as i64),
        };
    }
    match ty {
        PlyType::I8 => w.write_all(&(v as i8).to_le_bytes()),
        PlyType::U8 => w.write_all(&(v as u8).to_le_bytes()),
        PlyType::I16 => w.write_all(&(v as i16).to_le_bytes()),
        PlyType::U16 => w.write_all(&(v as u16).to_le_bytes()),
        PlyType::I32 => w.write_all(&(v as i32).to_le_bytes()),
        PlyType::U32 => w.write_all(&(v as u32).to_le_bytes()),
        PlyType::F32 => w.write_all(&(v as f32).to_le_bytes()),
        PlyType::F64 => w.write_all(&v.to_le_bytes()),
    }
}

/// Writes a PLY file (ASCII or binary little-endian).
///
/// # Errors
/// What the writer returns; big-endian output is refused with `InvalidInput`.
pub fn write(w: &mut dyn Write, encoding: PlyEncoding, elements: &[PlyOutElement]) -> std::io::Result<()> {
    let fmt = match encoding {
        PlyEncoding::Ascii => "ascii",
        PlyEncoding::BinaryLittleEndian => "binary_little_endian",
        PlyEncoding::BinaryBigEndian => {
            return Err(std::io::Error::new(std::io::ErrorKind::InvalidInput, "big-endian PLY is read only"));
        }
    };
    let ascii = encoding == PlyEncoding::Ascii;
    writeln!(w, "ply\nformat {fmt} 1.0\ncomment written by heapscan")?;
    for el in elements {
        writeln!(w, "element {} {}", el.name, el.count)?;
        for c in &el.columns {
            match c {
                PlyColumn::Scalar(name, ty, _) => writeln!(w, "property {} {name}", ty.name())?,
                PlyColumn::List(name, ty, _) => writeln!(w, "property list uchar {} {name}", ty.name())?,
            }
        }
    }
    writeln!(w, "end_header")?;
    for el in elements {
        for i in 0..el.count {
            for (k, c) in el.columns.iter().enumerate() {
                if ascii && k > 0 {
                    w.write_all(b" ")?;
                }
                match c {
                    PlyColumn::Scalar(_, ty, v) => write_value(w, *ty, v[i], ascii)?,
                    PlyColumn::List(_, ty, v) => {
                        write_value(w, PlyType::U8, v[i].len() as f64, ascii)?;
                        for &x in &v[i] {
                            if ascii {
                                w.write_all(b" ")?;
                            }
                            write_value(w, *ty, x, ascii)?;
                        }
                    }
                }
            }
            if ascii {
                w.write_all(b"\n")?;
            }
        }
    }
    Ok(())
}
