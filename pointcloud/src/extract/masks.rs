//! Instance masks with their class, from a label image or from COCO annotations.

use std::collections::BTreeMap;

use crate::coco::CocoDataset;
use crate::error::{Error, Result};
use crate::mask::{LabelImage, Mask};

/// Class given to label-image instances that have no class mapping.
pub const DEFAULT_CLASS: (u32, &str) = (1, "object");

/// One instance to extract: its id, class and mask.
#[derive(Debug, Clone)]
pub struct InstanceMask {
    /// Instance id (the label value, or the COCO annotation id).
    pub id: u32,
    /// Class id (COCO category id; 1-based).
    pub class_id: u32,
    /// Class name.
    pub class_name: String,
    /// Detection confidence, when the masks come from a detector.
    pub score: Option<f32>,
    /// The pixels.
    pub mask: Mask,
}

/// One mask per non-zero id of a label image, in ascending id order, in a single pass over the pixels.
/// `classes` maps ids to (class id, name); unmapped ids get [`DEFAULT_CLASS`].
pub fn masks_from_labels(labels: &LabelImage, classes: &BTreeMap<u16, (u32, String)>) -> Vec<InstanceMask> {
    let (w, h) = (labels.width(), labels.height());
    let mut masks: BTreeMap<u16, Mask> = BTreeMap::new();
    for (i, &id) in labels.as_slice().iter().enumerate() {
        if id != 0 {
            masks.entry(id).or_insert_with(|| Mask::new(w, h)).set(i as u32 % w, i as u32 / w, true);
        }
    }
    masks
        .into_iter()
        .map(|(id, mask)| {
            let (class_id, class_name) =
                classes.get(&id).cloned().unwrap_or((DEFAULT_CLASS.0, DEFAULT_CLASS.1.to_string()));
            InstanceMask { id: id as u32, class_id, class_name, score: None, mask }
        })
        .collect()
}

/// The masks of one image of a COCO data set (ground truth or detections with scores).
///
/// # Errors
/// [`Error::Inconsistent`] when the image id is not in the data set or a mask cannot be decoded.
pub fn masks_from_coco(coco: &CocoDataset, image_id: u64) -> Result<Vec<InstanceMask>> {
    if !coco.images.iter().any(|i| i.id == image_id) {
        return Err(Error::inconsistent("COCO", format!("image id {image_id} is not in the data set")));
    }
    let names: BTreeMap<u64, &str> = coco.categories.iter().map(|c| (c.id, c.name.as_str())).collect();
    coco.annotations_of(image_id)
        .map(|a| {
            let mask = a
                .segmentation
                .to_mask()
                .map_err(|e| Error::inconsistent(format!("annotation {}", a.id), e.to_string()))?;
            Ok(InstanceMask {
                id: a.id as u32,
                class_id: a.category_id as u32,
                class_name: names.get(&a.category_id).unwrap_or(&"unknown").to_string(),
                score: a.score.map(|s| s as f32),
                mask,
            })
        })
        .collect()
}
