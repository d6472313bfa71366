//! Bounds on a PyTorch checkpoint checked before candle's pickle reader sees it.
//!
//! candle's reader builds the whole pickled object tree recursively and clones memoised objects deeply, so a
//! small hostile `data.pkl` can exhaust the stack (lists nested 200,000 deep) or the memory (a memoised list
//! doubled at every level); a tensor's shape is trusted for its allocation. [`check_pickle`] replays the pickle's
//! opcodes on a stack of sizes — depth and node count of each object, never the objects — and refuses a file
//! whose tree is deeper than [`MAX_PICKLE_DEPTH`] or larger than [`MAX_PICKLE_NODES`]; [`check_tensor_bytes`]
//! bounds each tensor by the zip entry that holds it.
//!
//! The opcodes replayed are those candle reads (protocol 2, as `torch.save` writes); any other is refused, as
//! candle would refuse it.

use std::collections::HashMap;
use std::path::Path;

use candle_core::Tensor;

/// Deepest object tree accepted (a state dict is about 6 levels deep; mmdetection's metadata adds a few).
pub const MAX_PICKLE_DEPTH: u32 = 256;

/// Most objects the reader may build, memo copies included (a Mask R-CNN state dict builds about 10,000).
pub const MAX_PICKLE_NODES: u64 = 16_000_000;

/// Largest `data.pkl` read (bytes): the pickle holds names and shapes, the tensors lie in other entries.
pub const MAX_PICKLE_BYTES: u64 = 256 << 20;

/// The most a deflated zip entry can expand (deflate's ratio limit, 1032:1, rounded up).
const MAX_DEFLATE_RATIO: u64 = 1100;

/// The size and depth of one object on the replayed stack.
#[derive(Debug, Clone, Copy)]
struct Shape {
    /// Levels of nesting, a scalar being 1.
    depth: u32,
    /// Objects in the tree, itself included.
    nodes: u64,
    /// A MARK, not an object.
    mark: bool,
}

impl Shape {
    const LEAF: Shape = Shape { depth: 1, nodes: 1, mark: false };
    const MARK: Shape = Shape { depth: 1, nodes: 1, mark: true };

    /// A container holding `items`.
    fn holding(items: &[Shape]) -> Shape {
        let mut out = Shape::LEAF;
        for s in items {
            out.absorb(*s);
        }
        out
    }

    /// Adds `child` to this container.
    fn absorb(&mut self, child: Shape) {
        self.depth = self.depth.max(child.depth.saturating_add(1));
        self.nodes = self.nodes.saturating_add(child.nodes);
    }
}

/// The replay: a stack and a memo of shapes, with the running count of objects built.
struct Replay<'a> {
    bytes: &'a [u8],
    at: usize,
    stack: Vec<Shape>,
    memo: HashMap<u32, Shape>,
    built: u64,
}

impl Replay<'_> {
    fn take(&mut self, n: usize) -> Result<&[u8], String> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        let Some(end) = end else {
            return Err(format!("ends inside an opcode's argument at byte {}", self.at));
        };
        let out = &self.bytes[self.at..end];
        self.at = end;
        Ok(out)
    }

    fn u32_arg(&mut self) -> Result<u32, String> {
        let b = self.take(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn line(&mut self) -> Result<(), String> {
        let rest = &self.bytes[self.at..];
        match rest.iter().position(|&b| b == b'\n') {
            Some(k) => {
                self.at += k + 1;
                Ok(())
            }
            None => Err(format!("a GLOBAL at byte {} has no end of line", self.at)),
        }
    }

    /// Counts `n` objects built (a deep copy builds them all again).
    fn count(&mut self, n: u64) -> Result<(), String> {
        self.built = self.built.saturating_add(n);
        if self.built > MAX_PICKLE_NODES {
            return Err(format!(
                "builds over {MAX_PICKLE_NODES} objects (memoised objects copied over and over)"
            ));
        }
        Ok(())
    }

    fn push(&mut self, s: Shape) -> Result<(), String> {
        if s.depth > MAX_PICKLE_DEPTH {
            return Err(format!("nests objects over {MAX_PICKLE_DEPTH} deep"));
        }
        self.stack.push(s);
        Ok(())
    }

    fn pop(&mut self) -> Result<Shape, String> {
        self.stack.pop().ok_or_else(|| format!("pops an empty stack at byte {}", self.at))
    }

    fn pop_to_mark(&mut self) -> Result<Vec<Shape>, String> {
        let Some(k) = self.stack.iter().rposition(|s| s.mark) else {
            return Err(format!("has no MARK for the opcode at byte {}", self.at));
        };
        let items = self.stack.split_off(k + 1);
        self.stack.pop();
        Ok(items)
    }

    /// Moves `items` into the container on top of the stack.
    fn fill_top(&mut self, items: &[Shape]) -> Result<(), String> {
        let mut top = self.pop()?;
        for s in items {
            top.absorb(*s);
        }
        self.push(top)
    }

    /// Replaces the top `n` objects by a new one holding them.
    fn wrap(&mut self, n: usize) -> Result<(), String> {
        let mut items = Vec::with_capacity(n);
        for _ in 0..n {
            items.push(self.pop()?);
        }
        self.push_container(&items)
    }

    /// Pushes a new container of `items`, which were on the stack.
    fn push_container(&mut self, items: &[Shape]) -> Result<(), String> {
        self.count(1)?;
        self.push(Shape::holding(items))
    }

    /// Skips an `n`-byte argument and pushes a scalar.
    fn leaf(&mut self, n: usize) -> Result<(), String> {
        self.take(n)?;
        self.count(1)?;
        self.push(Shape::LEAF)
    }

    fn run(&mut self) -> Result<(), String> {
        while self.at < self.bytes.len() {
            let at = self.at;
            let op = self.take(1)?[0];
            match op {
                // PROTO n
                0x80 => drop(self.take(1)?),
                // GLOBAL module\nname\n
                b'c' => {
                    self.line()?;
                    self.line()?;
                    self.leaf(0)?;
                }
                // BININT1, BININT2, BININT, BINFLOAT
                b'K' => self.leaf(1)?,
                b'M' => self.leaf(2)?,
                b'J' => self.leaf(4)?,
                b'G' => self.leaf(8)?,
                // LONG1 n bytes
                0x8a => {
                    let n = self.take(1)?[0] as usize;
                    self.leaf(n)?;
                }
                // BINUNICODE: its length is checked against what is left before anything is made of it
                b'X' => {
                    let n = self.u32_arg()? as usize;
                    self.leaf(n)?;
                }
                // NONE, NEWTRUE, NEWFALSE; an empty tuple, list, dict
                b'N' | 0x88 | 0x89 | b')' | b']' | b'}' | b'd' => self.leaf(0)?,
                b'(' => {
                    self.count(1)?;
                    self.push(Shape::MARK)?;
                }
                // BINPERSID, TUPLE1, TUPLE2, TUPLE3
                b'Q' | 0x85 => self.wrap(1)?,
                0x86 => self.wrap(2)?,
                0x87 => self.wrap(3)?,
                // REDUCE, BUILD, NEWOBJ: two objects into one
                b'R' | b'b' | 0x81 => self.wrap(2)?,
                b't' => {
                    let items = self.pop_to_mark()?;
                    self.push_container(&items)?;
                }
                // APPEND, SETITEM, APPENDS, SETITEMS
                b'a' => {
                    let v = self.pop()?;
                    self.fill_top(&[v])?;
                }
                b's' => {
                    let v = self.pop()?;
                    let k = self.pop()?;
                    self.fill_top(&[k, v])?;
                }
                b'e' | b'u' => {
                    let items = self.pop_to_mark()?;
                    self.fill_top(&items)?;
                }
                // BINGET, LONG_BINGET: candle pushes a deep copy
                b'h' | b'j' => {
                    let id = if op == b'h' { u32::from(self.take(1)?[0]) } else { self.u32_arg()? };
                    let s = *self.memo.get(&id).ok_or_else(|| format!("gets memo {id}, never put"))?;
                    self.count(s.nodes)?;
                    self.push(s)?;
                }
                // BINPUT, LONG_BINPUT: candle stores a deep copy
                b'q' | b'r' => {
                    let id = if op == b'q' { u32::from(self.take(1)?[0]) } else { self.u32_arg()? };
                    let top =
                        *self.stack.last().ok_or_else(|| format!("puts an empty stack at byte {at}"))?;
                    self.count(top.nodes)?;
                    self.memo.insert(id, top);
                }
                // STOP
                b'.' => return Ok(()),
                other => return Err(format!("unknown opcode 0x{other:02x} at byte {at}")),
            }
        }
        Err("ends without a STOP".into())
    }
}

/// Checks that replaying `pickle` builds a tree within [`MAX_PICKLE_DEPTH`] and [`MAX_PICKLE_NODES`].
///
/// # Errors
/// What exceeds a bound or is malformed, as text.
pub fn check_pickle(pickle: &[u8]) -> Result<(), String> {
    let mut replay = Replay { bytes: pickle, at: 0, stack: Vec::new(), memo: HashMap::new(), built: 0 };
    replay.run()
}

/// Checks that a tensor of `tensor_bytes` from `offset_bytes` on fits the zip entry that stores it, whose
/// declared size is bounded by what its compressed bytes can hold.
///
/// # Errors
/// The misfit, as text.
pub fn check_tensor_bytes(
    tensor_bytes: u64,
    offset_bytes: u64,
    entry_size: u64,
    entry_compressed: u64,
) -> Result<(), String> {
    if entry_size > entry_compressed.saturating_mul(MAX_DEFLATE_RATIO).saturating_add(1 << 16) {
        return Err(format!("its entry claims {entry_size} bytes from {entry_compressed} compressed"));
    }
    if tensor_bytes.saturating_add(offset_bytes) > entry_size {
        return Err(format!(
            "a tensor of {tensor_bytes} bytes at offset {offset_bytes} overruns its entry of {entry_size} bytes"
        ));
    }
    Ok(())
}

/// Checks every pickle of a PyTorch zip checkpoint against [`check_pickle`] before candle's
/// reader builds it.
pub(crate) fn check_pth(path: &Path) -> std::result::Result<(), String> {
    use std::io::Read;
    let file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mut zip =
        zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(|e| format!("not a zip: {e}"))?;
    for k in 0..zip.len() {
        let mut entry = zip.by_index(k).map_err(|e| e.to_string())?;
        let name = entry.name().map_err(|e| e.to_string())?.into_owned();
        if !name.ends_with("data.pkl") {
            continue;
        }
        let limit = MAX_PICKLE_BYTES;
        let mut bytes = Vec::new();
        (&mut entry).take(limit + 1).read_to_end(&mut bytes).map_err(|e| format!("{name}: {e}"))?;
        if bytes.len() as u64 > limit {
            return Err(format!("{name} is over {limit} bytes"));
        }
        check_pickle(&bytes).map_err(|e| format!("{name}: {e}"))?;
    }
    Ok(())
}

/// candle's `read_all_with_key`, with each tensor's size checked against the zip entry that holds it before it
/// is allocated.
pub(crate) fn read_pth_tensors(path: &Path, key: Option<&str>) -> candle_core::Result<Vec<(String, Tensor)>> {
    let pth = candle_core::pickle::PthTensors::new(path, key)?;
    let file = std::fs::File::open(path)?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file)).map_err(candle_core::Error::wrap)?;
    let mut names: Vec<&String> = pth.tensor_infos().keys().collect();
    names.sort();
    let mut tensors = Vec::with_capacity(names.len());
    for name in names {
        let info = &pth.tensor_infos()[name];
        let entry = zip.by_name(&info.path).map_err(candle_core::Error::wrap)?;
        let elements = info.layout.dims().iter().try_fold(1u64, |n, &d| n.checked_mul(d as u64));
        let bytes = elements.map_or(u64::MAX, |n| n.saturating_mul(info.dtype.size_in_bytes() as u64));
        check_tensor_bytes(bytes, info.layout.start_offset() as u64, entry.size(), entry.compressed_size())
            .map_err(|e| candle_core::Error::Msg(format!("tensor {name} ({}): {e}", info.path)))?;
        drop(entry);
        if let Some(t) = pth.get(name)? {
            tensors.push((name.clone(), t));
        }
    }
    Ok(tensors)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A pickle of `depth` lists nested in each other.
    fn nested_lists(depth: usize) -> Vec<u8> {
        let mut p = vec![0x80, 2];
        p.extend(std::iter::repeat_n(b']', depth));
        p.extend(std::iter::repeat_n(b'a', depth - 1));
        p.push(b'.');
        p
    }

    #[test]
    fn depth_is_counted_exactly() {
        // `depth` lists nest `depth` levels: the bound is accepted, one more refused.
        check_pickle(&nested_lists(MAX_PICKLE_DEPTH as usize)).unwrap();
        let err = check_pickle(&nested_lists(MAX_PICKLE_DEPTH as usize + 1)).unwrap_err();
        assert!(err.contains("deep"), "{err}");
        assert!(check_pickle(&nested_lists(200_000)).is_err());
    }

    #[test]
    fn memo_doubling_is_refused() {
        // x = []; then 40 times: x = [x, x] through the memo: 2^40 objects from 200 bytes.
        let mut p = vec![0x80, 2, b']', b'q', 0];
        for _ in 0..40 {
            p.extend([b'(', b'h', 0, b'h', 0, b't', b'q', 0]);
        }
        p.push(b'.');
        let err = check_pickle(&p).unwrap_err();
        assert!(err.contains("objects"), "{err}");
    }

    #[test]
    fn a_state_dict_shape_passes() {
        // {"w": rebuild(persistent(("storage", global, "0", "cpu", 4)), 0, (2, 2), (2, 1), False, od())}
        let mut p = vec![0x80, 2, b'}', b'q', 0, b'(', b'X', 1, 0, 0, 0, b'w'];
        p.extend(b"ctorch._utils\n_rebuild_tensor_v2\n");
        p.extend([b'(', b'(', b'X', 7, 0, 0, 0]);
        p.extend(b"storage");
        p.extend(b"ctorch\nFloatStorage\n");
        p.extend([b'X', 1, 0, 0, 0, b'0', b'X', 3, 0, 0, 0, b'c', b'p', b'u', b'K', 4, b't', b'Q']);
        p.extend([b'K', 0, b'K', 2, b'K', 2, 0x86, b'K', 2, b'K', 1, 0x86, 0x89]);
        p.extend(b"ccollections\nOrderedDict\n");
        p.extend([b')', b'R', b't', b'R', b'u', b'.']);
        check_pickle(&p).unwrap();
    }

    #[test]
    fn malformed_pickles_are_refused() {
        for (bytes, what) in [
            (&b"\x80\x02"[..], "STOP"),
            (&b"\x80\x02X\xff\xff\xff\x7f."[..], "argument"),
            (&b"\x80\x02a."[..], "empty"),
            (&b"\x80\x02h\x05."[..], "memo 5"),
            (&b"\x80\x02K\x01t."[..], "MARK"),
            (&b"\x80\x02\xfe."[..], "0xfe"),
        ] {
            let err = check_pickle(bytes).unwrap_err();
            assert!(err.contains(what), "{what}: {err}");
        }
    }

    #[test]
    fn tensor_sizes_are_bounded_by_their_entry() {
        check_tensor_bytes(400, 0, 400, 400).unwrap();
        assert!(check_tensor_bytes(401, 0, 400, 400).is_err());
        assert!(check_tensor_bytes(400, 4, 400, 400).is_err());
        assert!(check_tensor_bytes(u64::MAX, 0, 400, 400).is_err());
        // A deflated entry that claims more than deflate can expand to.
        assert!(check_tensor_bytes(8, 0, 1 << 40, 1000).is_err());
    }
}
