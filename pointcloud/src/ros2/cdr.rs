//! OMG CDR (XCDR1, little-endian) as ROS 2 serialises messages: a 4-byte encapsulation header, then each
//! primitive aligned to its own size (at most 8) relative to the end of that header; strings as a `u32`
//! length that counts the terminating NUL; sequences as a `u32` count then the elements.

/// Encapsulation header of little-endian plain CDR.
const CDR_LE: [u8; 4] = [0x00, 0x01, 0x00, 0x00];

/// Writes a CDR message.
#[derive(Debug, Default)]
pub struct CdrWriter {
    buf: Vec<u8>,
}

impl CdrWriter {
    /// A writer with the encapsulation header written.
    pub fn new() -> Self {
        Self { buf: CDR_LE.to_vec() }
    }

    fn align(&mut self, n: usize) {
        while !(self.buf.len() - 4).is_multiple_of(n) {
            self.buf.push(0);
        }
    }

    /// `uint8` / `bool`.
    pub fn u8(&mut self, v: u8) {
        self.buf.push(v);
    }

    /// `int32`.
    pub fn i32(&mut self, v: i32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `uint32`.
    pub fn u32(&mut self, v: u32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `float32`.
    pub fn f32(&mut self, v: f32) {
        self.align(4);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `float64`.
    pub fn f64(&mut self, v: f64) {
        self.align(8);
        self.buf.extend_from_slice(&v.to_le_bytes());
    }

    /// `string`.
    pub fn string(&mut self, s: &str) {
        self.u32(s.len() as u32 + 1);
        self.buf.extend_from_slice(s.as_bytes());
        self.buf.push(0);
    }

    /// `uint8[]`.
    pub fn bytes(&mut self, b: &[u8]) {
        self.u32(b.len() as u32);
        self.buf.extend_from_slice(b);
    }

    /// The encoded message.
    pub fn finish(self) -> Vec<u8> {
        self.buf
    }
}

/// Reads a CDR message written by [`CdrWriter`] (or any little-endian XCDR1 encoder).
pub struct CdrReader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> CdrReader<'a> {
    /// A reader over a whole message, header included.
    ///
    /// # Errors
    /// A message when the encapsulation is not little-endian plain CDR.
    pub fn new(buf: &'a [u8]) -> Result<Self, String> {
        if buf.len() < 4 || buf[..2] != CDR_LE[..2] {
            return Err("not a little-endian CDR message".into());
        }
        Ok(Self { buf, pos: 4 })
    }

    fn align(&mut self, n: usize) {
        while !(self.pos - 4).is_multiple_of(n) {
            self.pos += 1;
        }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], String> {
        let s = self.buf.get(self.pos..self.pos + n).ok_or("CDR message ends early")?;
        self.pos += n;
        Ok(s)
    }

    /// `uint8` / `bool`.
    ///
    /// # Errors
    /// When the message ends early.
    pub fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1)?[0])
    }

    /// `uint32`.
    ///
    /// # Errors
    /// When the message ends early.
    pub fn u32(&mut self) -> Result<u32, String> {
        self.align(4);
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    /// `int32`.
    ///
    /// # Errors
    /// When the message ends early.
    pub fn i32(&mut self) -> Result<i32, String> {
        Ok(self.u32()? as i32)
    }

    /// `float64`.
    ///
    /// # Errors
    /// When the message ends early.
    pub fn f64(&mut self) -> Result<f64, String> {
        self.align(8);
        let b = self.take(8)?;
        let mut a = [0u8; 8];
        a.copy_from_slice(b);
        Ok(f64::from_le_bytes(a))
    }

    /// `string`.
    ///
    /// # Errors
    /// When the message ends early or the string is not NUL-terminated UTF-8.
    pub fn string(&mut self) -> Result<String, String> {
        let n = self.u32()? as usize;
        let b = self.take(n)?;
        let (text, nul) = b.split_at(n.saturating_sub(1));
        if nul != [0] {
            return Err("CDR string is not NUL-terminated".into());
        }
        String::from_utf8(text.to_vec()).map_err(|_| "CDR string is not UTF-8".to_string())
    }

    /// `uint8[]`.
    ///
    /// # Errors
    /// When the message ends early.
    pub fn bytes(&mut self) -> Result<&'a [u8], String> {
        let n = self.u32()? as usize;
        self.take(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn alignment_and_round_trip() {
        let mut w = CdrWriter::new();
        w.u8(7);
        w.u32(0xdead_beef);
        w.string("ab");
        w.f64(1.5);
        let b = w.finish();
        // header 4 | u8 at 0 | pad to 4 | u32 at 4..8 | len 3 at 8..12 | "ab\0" 12..15 | pad to 16 | f64 16..24
        assert_eq!(b.len(), 4 + 24);
        assert_eq!(&b[4 + 8..4 + 12], &3u32.to_le_bytes());
        let mut r = CdrReader::new(&b).expect("cdr");
        assert_eq!(r.u8(), Ok(7));
        assert_eq!(r.u32(), Ok(0xdead_beef));
        assert_eq!(r.string().as_deref(), Ok("ab"));
        assert_eq!(r.f64(), Ok(1.5));
        assert!(r.u32().is_err());
    }
}
