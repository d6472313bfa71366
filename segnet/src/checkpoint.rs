//! Reading detector checkpoints (PyTorch `.pth` through candle's pickle reader, or safetensors) and mapping the
//! torchvision and mmdetection key layouts onto one internal layout.
//!
//! Internal names: `backbone.{conv1,bn1,layerS.B.{convK,bnK,downsample.0,downsample.1}}`, `fpn.{lateral,output}.I`,
//! `rpn.{conv,cls,reg}`, `box.S.{fc1,fc2,cls,reg}`, `mask.S.{convK,upsample,logits}`.

use crate::{Error, Result};
use candle_core::{Device, Tensor};
use std::cell::RefCell;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// The framework whose key names and test-time conventions a checkpoint follows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Layout {
    /// torchvision's `maskrcnn_resnet50_fpn` (`backbone.body.*`, `rpn.head.*`, `roi_heads.*`).
    Torchvision,
    /// mmdetection's `mask_rcnn_r50_fpn` / `cascade_mask_rcnn_r50_fpn` (`backbone.*`, `neck.*`, `rpn_head.*`,
    /// `roi_head.*`).
    Mmdetection,
}

impl std::fmt::Display for Layout {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Layout::Torchvision => "torchvision",
            Layout::Mmdetection => "mmdetection",
        })
    }
}

/// The tensors of a checkpoint under internal names, with bookkeeping of what the architecture used.
#[derive(Debug)]
pub struct Weights {
    path: PathBuf,
    layout: Layout,
    tensors: BTreeMap<String, Tensor>,
    original: BTreeMap<String, String>,
    used: RefCell<BTreeSet<String>>,
    missing: RefCell<Vec<String>>,
}

/// Keys that carry no weights (BatchNorm's counter).
fn ignorable(key: &str) -> bool {
    key.ends_with("num_batches_tracked")
}

impl Weights {
    /// Reads a checkpoint; `.safetensors` by extension, anything else as a PyTorch zip checkpoint (a plain state
    /// dict, or mmdetection's `{"meta", "state_dict"}`).
    ///
    /// # Errors
    /// [`Error::Checkpoint`] when the file cannot be read or holds no tensors; [`Error::KeyMismatch`] when its
    /// keys follow neither layout.
    pub fn read(path: &Path) -> Result<Self> {
        let fail = |reason: String| Error::Checkpoint { path: path.to_path_buf(), reason };
        if !path.is_file() {
            return Err(fail("no such file".into()));
        }
        let is_safetensors = path.extension().is_some_and(|e| e.eq_ignore_ascii_case("safetensors"));
        let raw: Vec<(String, Tensor)> = if is_safetensors {
            candle_core::safetensors::load(path, &Device::Cpu)
                .map_err(|e| fail(format!("not a readable safetensors file: {e}")))?
                .into_iter()
                .collect()
        } else {
            crate::pth_guard::check_pth(path)
                .map_err(|e| fail(format!("not a readable PyTorch checkpoint: {e}")))?;
            let read = |key| {
                std::panic::catch_unwind(|| crate::pth_guard::read_pth_tensors(path, key))
                    .map_err(|_| fail("the PyTorch reader failed on this file".into()))
            };
            match read(Some("state_dict"))? {
                Ok(t) if !t.is_empty() => t,
                _ => read(None)?.map_err(|e| fail(format!("not a readable PyTorch checkpoint: {e}")))?,
            }
        };
        Self::from_tensors(path, raw)
    }

    /// Builds the store from named tensors in either layout (`path` names the source in errors).
    ///
    /// # Errors
    /// As [`Weights::read`].
    pub fn from_tensors(path: &Path, raw: Vec<(String, Tensor)>) -> Result<Self> {
        let raw: Vec<(String, Tensor)> = raw.into_iter().filter(|(k, _)| !ignorable(k)).collect();
        if raw.is_empty() {
            return Err(Error::Checkpoint { path: path.to_path_buf(), reason: "holds no tensors".into() });
        }
        let layout = if raw.iter().any(|(k, _)| k.starts_with("backbone.body.")) {
            Layout::Torchvision
        } else if raw.iter().any(|(k, _)| k.starts_with("neck.") || k.starts_with("roi_head.")) {
            Layout::Mmdetection
        } else {
            let mut sample: Vec<String> = raw.iter().map(|(k, _)| k.clone()).collect();
            sample.sort();
            sample.truncate(20);
            return Err(Error::KeyMismatch {
                path: path.to_path_buf(),
                layout: "unknown".into(),
                reason: "keys follow neither torchvision's Mask R-CNN nor mmdetection's (Cascade) Mask R-CNN"
                    .into(),
                missing: vec!["backbone.body.* or neck.*".into()],
                unexpected: sample,
            });
        };
        let mut tensors = BTreeMap::new();
        let mut original = BTreeMap::new();
        for (key, t) in raw {
            let name = match layout {
                Layout::Torchvision => torchvision_name(&key),
                Layout::Mmdetection => mmdetection_name(&key),
            }
            .unwrap_or_else(|| format!("?{key}"));
            original.insert(name.clone(), key);
            tensors.insert(name, t.to_dtype(candle_core::DType::F32)?);
        }
        Ok(Weights {
            path: path.to_path_buf(),
            layout,
            tensors,
            original,
            used: RefCell::new(BTreeSet::new()),
            missing: RefCell::new(Vec::new()),
        })
    }

    /// The recognised layout.
    pub fn layout(&self) -> Layout {
        self.layout
    }

    /// Whether an internal key is present.
    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// The tensor under an internal key; a missing key is remembered for the final report.
    ///
    /// # Errors
    /// [`Error::KeyMismatch`] naming the key.
    pub fn get(&self, name: &str) -> Result<Tensor> {
        match self.tensors.get(name) {
            Some(t) => {
                self.used.borrow_mut().insert(name.to_string());
                Ok(t.clone())
            }
            None => {
                self.missing.borrow_mut().push(external_name(self.layout, name));
                Err(self.mismatch("a weight is missing"))
            }
        }
    }

    /// The tensor under an internal key, checked against a shape.
    ///
    /// # Errors
    /// As [`Weights::get`], or [`Error::WeightShape`].
    pub fn get_shaped(&self, name: &str, shape: &[usize]) -> Result<Tensor> {
        let t = self.get(name)?;
        if t.dims() != shape {
            return Err(Error::WeightShape {
                name: self.external(name),
                expected: shape.to_vec(),
                found: t.dims().to_vec(),
            });
        }
        Ok(t)
    }

    /// The number of indexed children under `prefix` (`prefix.0.…`, `prefix.1.…`, …).
    pub fn count_children(&self, prefix: &str) -> usize {
        let p = format!("{prefix}.");
        let mut n = 0;
        while self.tensors.keys().any(|k| k.starts_with(&format!("{p}{n}."))) {
            n += 1;
        }
        n
    }

    /// The error for a checkpoint whose keys do not fit: the missing keys so far, and the keys that no part of
    /// either architecture uses (all unused keys, once every part has been built).
    pub fn mismatch(&self, reason: &str) -> Error {
        self.mismatch_listing(reason, false)
    }

    fn mismatch_listing(&self, reason: &str, all_unused: bool) -> Error {
        let used = self.used.borrow();
        let unexpected: Vec<String> = self
            .tensors
            .keys()
            .filter(|k| if all_unused { !used.contains(*k) } else { k.starts_with('?') })
            .map(|k| self.external(k))
            .take(20)
            .collect();
        Error::KeyMismatch {
            path: self.path.clone(),
            layout: self.layout.to_string(),
            reason: reason.to_string(),
            missing: self.missing.borrow().iter().take(20).cloned().collect(),
            unexpected,
        }
    }

    /// After building: an error if any key was missing or is left unused.
    ///
    /// # Errors
    /// [`Error::KeyMismatch`].
    pub fn finish(&self) -> Result<()> {
        let used = self.used.borrow();
        if self.missing.borrow().is_empty() && self.tensors.keys().all(|k| used.contains(k)) {
            Ok(())
        } else {
            Err(self
                .mismatch_listing("the checkpoint does not match the architecture its keys describe", true))
        }
    }

    /// The checkpoint's own name for an internal key.
    fn external(&self, name: &str) -> String {
        self.original.get(name).cloned().unwrap_or_else(|| external_name(self.layout, name))
    }
}

/// The key a checkpoint of `layout` would use for an internal name (the current torchvision generation).
pub fn external_name(layout: Layout, internal: &str) -> String {
    // The mask head's numbered convolutions carry their index in the segment name (`conv2`).
    let (stage_conv, internal) = match internal.split('.').collect::<Vec<_>>().as_slice() {
        ["mask", stage, conv, tail @ ..]
            if conv.starts_with("conv") && conv[4..].parse::<usize>().is_ok() =>
        {
            (Some((stage.to_string(), conv[4..].to_string())), tail.join("."))
        }
        _ => (None, internal.to_string()),
    };
    if let Some((stage, k)) = stage_conv {
        return match layout {
            Layout::Torchvision => format!("roi_heads.mask_head.{k}.0.{internal}"),
            Layout::Mmdetection => format!("roi_head.mask_head.{stage}.convs.{k}.conv.{internal}"),
        };
    }
    let rules: &[(&str, &str)] = match layout {
        Layout::Torchvision => &[
            ("backbone", "backbone.body"),
            ("fpn.lateral.*", "backbone.fpn.inner_blocks.*.0"),
            ("fpn.output.*", "backbone.fpn.layer_blocks.*.0"),
            ("rpn.conv", "rpn.head.conv.0.0"),
            ("rpn.cls", "rpn.head.cls_logits"),
            ("rpn.reg", "rpn.head.bbox_pred"),
            ("box.0.fc1", "roi_heads.box_head.fc6"),
            ("box.0.fc2", "roi_heads.box_head.fc7"),
            ("box.0.cls", "roi_heads.box_predictor.cls_score"),
            ("box.0.reg", "roi_heads.box_predictor.bbox_pred"),
            ("mask.0.upsample", "roi_heads.mask_predictor.conv5_mask"),
            ("mask.0.logits", "roi_heads.mask_predictor.mask_fcn_logits"),
        ],
        Layout::Mmdetection => &[
            ("backbone", "backbone"),
            ("fpn.lateral.*", "neck.lateral_convs.*.conv"),
            ("fpn.output.*", "neck.fpn_convs.*.conv"),
            ("rpn.conv", "rpn_head.rpn_conv"),
            ("rpn.cls", "rpn_head.rpn_cls"),
            ("rpn.reg", "rpn_head.rpn_reg"),
            ("box.*.fc1", "roi_head.bbox_head.*.shared_fcs.0"),
            ("box.*.fc2", "roi_head.bbox_head.*.shared_fcs.1"),
            ("box.*.cls", "roi_head.bbox_head.*.fc_cls"),
            ("box.*.reg", "roi_head.bbox_head.*.fc_reg"),
            ("mask.*.upsample", "roi_head.mask_head.*.upsample"),
            ("mask.*.logits", "roi_head.mask_head.*.conv_logits"),
        ],
    };
    rewrite(&internal, rules).unwrap_or(internal)
}

/// The class names a checkpoint carries, when it does: mmdetection's `meta.CLASSES` (a tuple of strings) in a
/// PyTorch file, or the class names of a heapscan-trained safetensors model. `None` for torchvision checkpoints
/// and anything unreadable.
pub fn class_names(path: &Path) -> Option<Vec<String>> {
    use candle_core::pickle::{Object, Stack};
    if let Ok(Some(meta)) = detector_metadata(path) {
        return Some(meta.class_names);
    }
    let file = std::fs::File::open(path).ok()?;
    let mut zip = zip::ZipArchive::new(std::io::BufReader::new(file)).ok()?;
    let name =
        zip.file_names().filter_map(|n| n.ok().map(|n| n.into_owned())).find(|n| n.ends_with("data.pkl"))?;
    crate::pth_guard::check_pth(path).ok()?;
    let entry = zip.by_name(&name).ok()?;
    let mut reader = std::io::BufReader::new(entry);
    let mut stack = Stack::empty();
    stack.read_loop(&mut reader).ok()?;
    let lookup = |o: Object, key: &str| match o {
        Object::Dict(kv) => {
            kv.into_iter().find(|(k, _)| *k == Object::Unicode(key.to_string())).map(|(_, v)| v)
        }
        _ => None,
    };
    let classes = lookup(lookup(stack.finalize().ok()?, "meta")?, "CLASSES")?;
    let items = match classes {
        Object::Tuple(v) | Object::List(v) => v,
        _ => return None,
    };
    items.into_iter().map(|o| o.unicode().ok()).collect()
}

/// Writes named tensors as safetensors with a JSON value under one metadata key, atomically.
///
/// # Errors
/// [`Error::Checkpoint`] or [`Error::Io`] naming the file.
pub(crate) fn write_safetensors(
    path: &Path,
    tensors: &[(String, Tensor)],
    key: &str,
    value: &serde_json::Value,
) -> Result<()> {
    let meta = std::collections::HashMap::from([(key.to_string(), value.to_string())]);
    let bytes = safetensors::serialize(tensors.iter().map(|(n, t)| (n.as_str(), t)), Some(meta))
        .map_err(|e| Error::Checkpoint { path: path.to_path_buf(), reason: format!("safetensors: {e}") })?;
    heapscan_pointcloud::io::write_atomic(path, |w| w.write_all(&bytes))?;
    Ok(())
}

/// Reads a safetensors file written by [`write_safetensors`]: the JSON under `key` and the tensors; `what` names
/// the kind of file in the error when the key is absent.
///
/// # Errors
/// [`Error::Checkpoint`] naming the file.
pub(crate) fn read_safetensors(
    path: &Path,
    key: &str,
    what: &str,
) -> Result<(serde_json::Value, std::collections::HashMap<String, Tensor>)> {
    let bad = |reason: String| Error::Checkpoint { path: path.to_path_buf(), reason };
    let bytes = std::fs::read(path).map_err(|e| Error::Io { path: path.to_path_buf(), source: e })?;
    let json = safetensors_metadata(&bytes, key)
        .map_err(bad)?
        .ok_or_else(|| bad(format!("no {key} metadata: not {what}")))?;
    let value: serde_json::Value = serde_json::from_str(&json).map_err(|e| bad(format!("{key}: {e}")))?;
    let tensors =
        candle_core::safetensors::load_buffer(&bytes, &Device::Cpu).map_err(|e| bad(e.to_string()))?;
    Ok((value, tensors))
}

/// The metadata value under `key` of safetensors bytes (`Ok(None)` when absent).
fn safetensors_metadata(bytes: &[u8], key: &str) -> std::result::Result<Option<String>, String> {
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(bytes).map_err(|e| format!("not a safetensors file: {e}"))?;
    Ok(meta.metadata().as_ref().and_then(|m| m.get(key)).cloned())
}

/// The metadata key of a detector trained by heapscan: class names and the input size it was trained at.
pub const DETECTOR_KEY: &str = "heapscan.detector";

/// What a heapscan-trained detector file says about itself.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DetectorMetadata {
    /// Class names in the model's order.
    pub class_names: Vec<String>,
    /// Short side the images were resized to in training.
    pub min_size: usize,
    /// Longest side allowed in training.
    pub max_size: usize,
    /// The RPN's anchor side on each level P2–P6 when not mmdetection's 32–512 (absent in older files).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub anchor_sizes: Option<Vec<f32>>,
}

/// The largest input side (pixels) a detector's metadata may ask images to be resized to: past it the feature maps of
/// one image no longer fit in memory.
pub const MAX_INPUT_SIDE: usize = 4096;

/// The largest safetensors header read for metadata (bytes); safetensors itself refuses headers past 100 MiB.
const MAX_HEADER_BYTES: usize = 100 << 20;

impl DetectorMetadata {
    /// Rejects metadata that cannot describe a detector: no classes, a class named twice, input sizes that are
    /// zero, inverted or past [`MAX_INPUT_SIDE`].
    ///
    /// # Errors
    /// The reason, as text.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.class_names.is_empty() {
            return Err("no class names".into());
        }
        if let Some((i, j)) = heapscan_pointcloud::io::first_duplicate(&self.class_names) {
            return Err(format!("class {i} and class {j} are both named {:?}", self.class_names[j]));
        }
        if self.min_size == 0 || self.min_size > self.max_size || self.max_size > MAX_INPUT_SIDE {
            return Err(format!(
                "input size min_size {} / max_size {}: both must lie in 1..={MAX_INPUT_SIDE} with min_size ≤ max_size",
                self.min_size, self.max_size
            ));
        }
        Ok(())
    }
}

/// The metadata of a heapscan-trained detector: `Ok(None)` for a file that is not safetensors, or a safetensors
/// file from elsewhere (no `heapscan.detector` key).
///
/// # Errors
/// [`Error::Checkpoint`] naming the file: a safetensors file whose header cannot be read, or whose
/// `heapscan.detector` metadata is not valid JSON of [`DetectorMetadata`] or fails [`DetectorMetadata::validate`].
pub fn detector_metadata(path: &Path) -> Result<Option<DetectorMetadata>> {
    if !path.extension().is_some_and(|e| e.eq_ignore_ascii_case("safetensors")) {
        return Ok(None);
    }
    let bad = |reason: String| Error::Checkpoint { path: path.to_path_buf(), reason };
    // Only the header is needed: its length is the first 8 bytes.
    use std::io::Read;
    let mut file =
        std::fs::File::open(path).map_err(|e| Error::Io { path: path.to_path_buf(), source: e })?;
    let file_len = file.metadata().map(|m| m.len()).unwrap_or(0);
    let mut len = [0u8; 8];
    file.read_exact(&mut len).map_err(|_| bad("shorter than a safetensors header".into()))?;
    let n = u64::from_le_bytes(len);
    if n > file_len.saturating_sub(8) || n > MAX_HEADER_BYTES as u64 {
        return Err(bad(format!("its header claims {n} bytes, the file has {file_len}")));
    }
    let mut header = vec![0u8; n as usize];
    file.read_exact(&mut header).map_err(|e| bad(format!("header unreadable: {e}")))?;
    let header: serde_json::Value =
        serde_json::from_slice(&header).map_err(|e| bad(format!("header is not JSON: {e}")))?;
    let Some(entry) = header.get("__metadata__").and_then(|m| m.get(DETECTOR_KEY)) else {
        return Ok(None);
    };
    let json = entry.as_str().ok_or_else(|| bad(format!("{DETECTOR_KEY} metadata is not a string")))?;
    let meta: DetectorMetadata =
        serde_json::from_str(json).map_err(|e| bad(format!("{DETECTOR_KEY} metadata: {e}")))?;
    meta.validate().map_err(|e| bad(format!("{DETECTOR_KEY} metadata: {e}")))?;
    Ok(Some(meta))
}

/// Replaces a key's leading `from` segments (`*` matches one index segment, kept) by `to` (`*` inserts it).
fn rewrite(key: &str, rules: &[(&str, &str)]) -> Option<String> {
    let segments: Vec<&str> = key.split('.').collect();
    for (from, to) in rules {
        let pattern: Vec<&str> = from.split('.').collect();
        if segments.len() <= pattern.len() {
            continue;
        }
        let mut wild = Vec::new();
        let matched = pattern.iter().zip(&segments).all(|(p, s)| {
            if *p == "*" {
                wild.push(*s);
                s.parse::<usize>().is_ok()
            } else {
                p == s
            }
        });
        if !matched {
            continue;
        }
        let mut wild = wild.into_iter();
        let head: Vec<String> = to
            .split('.')
            .map(|t| if t == "*" { wild.next().unwrap_or("0").to_string() } else { t.to_string() })
            .collect();
        let tail = &segments[pattern.len()..];
        return Some(format!("{}.{}", head.join("."), tail.join(".")));
    }
    None
}

fn torchvision_name(key: &str) -> Option<String> {
    // The mask head's numbered convs: old `mask_fcn1..4`, new `0..3.0` (Conv2dNormActivation).
    if let Some(rest) = key.strip_prefix("roi_heads.mask_head.mask_fcn") {
        let (k, tail) = rest.split_once('.')?;
        let k: usize = k.parse().ok()?;
        return Some(format!("mask.0.conv{}.{tail}", k.checked_sub(1)?));
    }
    if let Some(rest) = key.strip_prefix("roi_heads.mask_head.") {
        let (k, tail) = rest.split_once('.')?;
        let tail = tail.strip_prefix("0.")?;
        return Some(format!("mask.0.conv{k}.{tail}"));
    }
    rewrite(
        key,
        &[
            ("backbone.body", "backbone"),
            ("backbone.fpn.inner_blocks.*.0", "fpn.lateral.*"),
            ("backbone.fpn.inner_blocks.*", "fpn.lateral.*"),
            ("backbone.fpn.layer_blocks.*.0", "fpn.output.*"),
            ("backbone.fpn.layer_blocks.*", "fpn.output.*"),
            ("rpn.head.conv.0.0", "rpn.conv"),
            ("rpn.head.conv", "rpn.conv"),
            ("rpn.head.cls_logits", "rpn.cls"),
            ("rpn.head.bbox_pred", "rpn.reg"),
            ("roi_heads.box_head.fc6", "box.0.fc1"),
            ("roi_heads.box_head.fc7", "box.0.fc2"),
            ("roi_heads.box_predictor.cls_score", "box.0.cls"),
            ("roi_heads.box_predictor.bbox_pred", "box.0.reg"),
            ("roi_heads.mask_predictor.conv5_mask", "mask.0.upsample"),
            ("roi_heads.mask_predictor.mask_fcn_logits", "mask.0.logits"),
        ],
    )
}

fn mmdetection_name(key: &str) -> Option<String> {
    if key.starts_with("backbone.") {
        return Some(key.to_string());
    }
    if let Some(rest) = key.strip_prefix("roi_head.mask_head.") {
        // Cascade: `roi_head.mask_head.S.convs.K.conv.*`; single stage: `roi_head.mask_head.convs.K.conv.*`.
        let (stage, rest) = match rest.split_once('.') {
            Some((s, r)) if s.parse::<usize>().is_ok() => (s, r),
            _ => ("0", rest),
        };
        if let Some(r) = rest.strip_prefix("convs.") {
            let (k, tail) = r.split_once('.')?;
            let tail = tail.strip_prefix("conv.")?;
            return Some(format!("mask.{stage}.conv{k}.{tail}"));
        }
        let (name, tail) = rest.split_once('.')?;
        let name = match name {
            "upsample" => "upsample",
            "conv_logits" => "logits",
            _ => return None,
        };
        return Some(format!("mask.{stage}.{name}.{tail}"));
    }
    if let Some(rest) = key.strip_prefix("roi_head.bbox_head.") {
        let (stage, rest) = match rest.split_once('.') {
            Some((s, r)) if s.parse::<usize>().is_ok() => (s, r),
            _ => ("0", rest),
        };
        let renamed = rewrite(
            rest,
            &[("shared_fcs.0", "fc1"), ("shared_fcs.1", "fc2"), ("fc_cls", "cls"), ("fc_reg", "reg")],
        )?;
        return Some(format!("box.{stage}.{renamed}"));
    }
    rewrite(
        key,
        &[
            ("neck.lateral_convs.*.conv", "fpn.lateral.*"),
            ("neck.fpn_convs.*.conv", "fpn.output.*"),
            ("rpn_head.rpn_conv", "rpn.conv"),
            ("rpn_head.rpn_cls", "rpn.cls"),
            ("rpn_head.rpn_reg", "rpn.reg"),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn torchvision_keys_old_and_new() {
        let cases = [
            ("backbone.body.layer1.0.conv1.weight", "backbone.layer1.0.conv1.weight"),
            ("backbone.fpn.inner_blocks.2.0.weight", "fpn.lateral.2.weight"),
            ("backbone.fpn.inner_blocks.2.bias", "fpn.lateral.2.bias"),
            ("backbone.fpn.layer_blocks.0.0.bias", "fpn.output.0.bias"),
            ("rpn.head.conv.0.0.weight", "rpn.conv.weight"),
            ("rpn.head.conv.weight", "rpn.conv.weight"),
            ("roi_heads.box_head.fc7.bias", "box.0.fc2.bias"),
            ("roi_heads.mask_head.mask_fcn3.weight", "mask.0.conv2.weight"),
            ("roi_heads.mask_head.3.0.bias", "mask.0.conv3.bias"),
            ("roi_heads.mask_predictor.mask_fcn_logits.weight", "mask.0.logits.weight"),
        ];
        for (k, want) in cases {
            assert_eq!(torchvision_name(k).as_deref(), Some(want), "{k}");
        }
        assert_eq!(torchvision_name("roi_heads.keypoint_head.0.weight"), None);
    }

    #[test]
    fn external_names_invert_the_mapping() {
        for (layout, key) in [
            (Layout::Torchvision, "backbone.body.layer3.1.bn2.weight"),
            (Layout::Torchvision, "backbone.fpn.inner_blocks.1.0.bias"),
            (Layout::Torchvision, "roi_heads.mask_head.2.0.weight"),
            (Layout::Torchvision, "roi_heads.box_predictor.bbox_pred.weight"),
            (Layout::Mmdetection, "roi_head.bbox_head.1.shared_fcs.0.weight"),
            (Layout::Mmdetection, "roi_head.mask_head.2.convs.3.conv.bias"),
            (Layout::Mmdetection, "neck.fpn_convs.3.conv.weight"),
        ] {
            let internal = match layout {
                Layout::Torchvision => torchvision_name(key),
                Layout::Mmdetection => mmdetection_name(key),
            }
            .unwrap();
            assert_eq!(external_name(layout, &internal), key);
        }
    }

    #[test]
    fn mmdetection_keys_cascade_and_single() {
        let cases = [
            ("backbone.layer2.0.downsample.1.running_var", "backbone.layer2.0.downsample.1.running_var"),
            ("neck.lateral_convs.3.conv.weight", "fpn.lateral.3.weight"),
            ("neck.fpn_convs.0.conv.bias", "fpn.output.0.bias"),
            ("rpn_head.rpn_reg.weight", "rpn.reg.weight"),
            ("roi_head.bbox_head.2.shared_fcs.1.weight", "box.2.fc2.weight"),
            ("roi_head.bbox_head.fc_cls.bias", "box.0.cls.bias"),
            ("roi_head.mask_head.1.convs.3.conv.weight", "mask.1.conv3.weight"),
            ("roi_head.mask_head.conv_logits.bias", "mask.0.logits.bias"),
            ("roi_head.mask_head.2.upsample.weight", "mask.2.upsample.weight"),
        ];
        for (k, want) in cases {
            assert_eq!(mmdetection_name(k).as_deref(), Some(want), "{k}");
        }
    }
}
