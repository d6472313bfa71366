//! COCO instance annotations (the `instances_*.json` layout that pycocotools reads), with RLE masks.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};
use crate::io::{read_bytes, write_atomic};
use crate::mask::Mask;
use crate::rle::Rle;

/// A COCO data set: images, categories and instance annotations.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct CocoDataset {
    /// Free-form description.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<serde_json::Value>,
    /// The images.
    pub images: Vec<CocoImage>,
    /// The annotations (instances).
    pub annotations: Vec<CocoAnnotation>,
    /// The categories.
    pub categories: Vec<CocoCategory>,
}

/// One image of a COCO data set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoImage {
    /// Image id, referred to by annotations.
    pub id: u64,
    /// Path of the image relative to the image folder.
    pub file_name: String,
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
}

/// One category.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    /// Category id (1-based in COCO).
    pub id: u64,
    /// Category name.
    pub name: String,
    /// Parent category name.
    #[serde(default)]
    pub supercategory: String,
}

/// RLE counts as COCO stores them: the compressed string, or (for crowd annotations) a plain list.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum RleCounts {
    /// pycocotools' compressed string.
    Compressed(String),
    /// Uncompressed run lengths.
    Plain(Vec<u32>),
}

/// A segmentation: an RLE mask, or polygons.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Segmentation {
    /// Run-length encoded mask, `size` = `[height, width]`.
    Rle {
        /// `[height, width]`.
        size: [u32; 2],
        /// The runs.
        counts: RleCounts,
    },
    /// Polygons as flat `[x0, y0, x1, y1, ...]` lists.
    Polygons(Vec<Vec<f64>>),
}

/// One instance annotation (or detection, with a score).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoAnnotation {
    /// Annotation id.
    pub id: u64,
    /// The image it belongs to.
    pub image_id: u64,
    /// Its category.
    pub category_id: u64,
    /// Its mask.
    pub segmentation: Segmentation,
    /// Mask area in pixels.
    pub area: f64,
    /// `[x, y, width, height]` in pixels, from the top-left corner of the top-left pixel.
    pub bbox: [f64; 4],
    /// 1 for a crowd region.
    #[serde(default)]
    pub iscrowd: u8,
    /// Detection confidence, present in result files.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score: Option<f64>,
}

impl Segmentation {
    /// The RLE of a mask, with compressed counts.
    pub fn from_mask(mask: &Mask) -> Self {
        let rle = Rle::encode(mask);
        Segmentation::Rle { size: rle.size, counts: RleCounts::Compressed(rle.to_compressed()) }
    }

    /// Decodes an RLE segmentation to a mask.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] for polygons (not rasterised here) and for malformed RLE.
    pub fn to_mask(&self) -> Result<Mask> {
        match self {
            Segmentation::Rle { size, counts: RleCounts::Compressed(s) } => {
                Rle::from_compressed(*size, s)?.decode()
            }
            Segmentation::Rle { size, counts: RleCounts::Plain(c) } => {
                Rle { size: *size, counts: c.clone() }.decode()
            }
            Segmentation::Polygons(_) => Err(Error::inconsistent(
                "segmentation",
                "polygon segmentations are not read; convert them to RLE (pycocotools frPyObjects)",
            )),
        }
    }
}

impl CocoAnnotation {
    /// An annotation whose area and box come from the mask.
    pub fn from_mask(id: u64, image_id: u64, category_id: u64, mask: &Mask) -> Self {
        let bbox = mask
            .bounding_box()
            .map(|b| [b.x0 as f64, b.y0 as f64, b.width() as f64, b.height() as f64])
            .unwrap_or([0.0; 4]);
        Self {
            id,
            image_id,
            category_id,
            segmentation: Segmentation::from_mask(mask),
            area: mask.count() as f64,
            bbox,
            iscrowd: 0,
            score: None,
        }
    }
}

impl CocoDataset {
    /// Reads a COCO JSON file and checks that every annotation refers to a listed image and category and that
    /// each RLE mask has its image's size.
    ///
    /// # Errors
    /// [`Error::Malformed`] naming the file and the first fault found.
    pub fn read(path: &Path) -> Result<Self> {
        let bytes = read_bytes(path)?;
        let ds: CocoDataset =
            serde_json::from_slice(&bytes).map_err(|e| Error::malformed(path, format!("COCO JSON: {e}")))?;
        ds.validate().map_err(|e| Error::malformed(path, e.to_string()))?;
        Ok(ds)
    }

    /// Writes the data set as JSON atomically.
    ///
    /// # Errors
    /// [`Error::Io`] when the file cannot be written.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_vec(self).map_err(|e| Error::malformed(path, e.to_string()))?;
        write_atomic(path, |w| w.write_all(&text))
    }

    /// Checks references between images, categories and annotations.
    ///
    /// # Errors
    /// [`Error::Inconsistent`] describing the first bad annotation.
    pub fn validate(&self) -> Result<()> {
        let lists = [
            ("images", self.images.iter().map(|i| i.id).collect::<Vec<_>>()),
            ("categories", self.categories.iter().map(|c| c.id).collect()),
            ("annotations", self.annotations.iter().map(|a| a.id).collect()),
        ];
        for (list, ids) in lists {
            if let Some((first, second)) = crate::io::first_duplicate(&ids) {
                return Err(Error::inconsistent(
                    format!("COCO {list}"),
                    format!("id {} appears twice, {list}[{first}] and {list}[{second}]", ids[first]),
                ));
            }
        }
        let images: BTreeMap<u64, &CocoImage> = self.images.iter().map(|i| (i.id, i)).collect();
        for a in &self.annotations {
            let what = || format!("annotation {}", a.id);
            let Some(img) = images.get(&a.image_id) else {
                return Err(Error::inconsistent(what(), format!("image_id {} is not listed", a.image_id)));
            };
            if !self.categories.iter().any(|c| c.id == a.category_id) {
                return Err(Error::inconsistent(
                    what(),
                    format!("category_id {} is not listed", a.category_id),
                ));
            }
            if let Segmentation::Rle { size, .. } = &a.segmentation
                && *size != [img.height, img.width]
            {
                return Err(Error::inconsistent(
                    what(),
                    format!("mask size {:?} differs from image {}x{}", size, img.width, img.height),
                ));
            }
        }
        Ok(())
    }

    /// The annotations of one image.
    pub fn annotations_of(&self, image_id: u64) -> impl Iterator<Item = &CocoAnnotation> {
        self.annotations.iter().filter(move |a| a.image_id == image_id)
    }
}

/// One detection of a COCO results file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoResult {
    /// The image.
    pub image_id: u64,
    /// The category.
    pub category_id: u64,
    /// Confidence.
    pub score: f64,
    /// `[x, y, w, h]` (computed from the mask when absent).
    #[serde(default)]
    pub bbox: Option<[f64; 4]>,
    /// The mask (required for `segm`).
    #[serde(default)]
    pub segmentation: Option<Segmentation>,
}

impl CocoResult {
    /// The result entry of a scored annotation (a detection written as a COCO annotation; score 0 when absent).
    pub fn from_annotation(a: &CocoAnnotation) -> Self {
        CocoResult {
            image_id: a.image_id,
            category_id: a.category_id,
            score: a.score.unwrap_or(0.0),
            bbox: Some(a.bbox),
            segmentation: Some(a.segmentation.clone()),
        }
    }
}

/// Reads a COCO results file (a JSON list of detections).
///
/// # Errors
/// [`Error::Malformed`] naming the file.
pub fn read_results(path: &Path) -> Result<Vec<CocoResult>> {
    let bytes = read_bytes(path)?;
    serde_json::from_slice(&bytes).map_err(|e| Error::malformed(path, format!("COCO results JSON: {e}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Result<CocoDataset> {
        let mut m = Mask::new(6, 4);
        m.set(2, 1, true);
        m.set(3, 1, true);
        m.set(3, 2, true);
        Ok(CocoDataset {
            info: None,
            images: vec![CocoImage { id: 3, file_name: "scene_0003/color.png".into(), width: 6, height: 4 }],
            annotations: vec![CocoAnnotation::from_mask(1, 3, 2, &m)],
            categories: vec![
                CocoCategory { id: 1, name: "carrot".into(), supercategory: "food".into() },
                CocoCategory { id: 2, name: "taro".into(), supercategory: "food".into() },
            ],
        })
    }

    #[test]
    fn round_trip_and_decode() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("coco.json");
        let ds = sample()?;
        ds.write(&p)?;
        let back = CocoDataset::read(&p)?;
        assert_eq!(back, ds);
        let a = &back.annotations[0];
        assert_eq!(a.bbox, [2.0, 1.0, 2.0, 2.0]);
        assert_eq!(a.area, 3.0);
        let m = a.segmentation.to_mask()?;
        assert!(m.get(3, 2) && !m.get(2, 2));
        Ok(())
    }

    #[test]
    fn rejects_inconsistent_and_truncated_files() -> Result<()> {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("bad.json");
        let mut ds = sample()?;
        ds.annotations[0].category_id = 9;
        ds.write(&p)?;
        let err = CocoDataset::read(&p).expect_err("bad category").to_string();
        assert!(err.contains("bad.json") && err.contains("category_id 9"), "{err}");
        let mut ds = sample()?;
        ds.images[0].width = 7;
        ds.write(&p)?;
        assert!(CocoDataset::read(&p).expect_err("size").to_string().contains("mask size"));
        let text = serde_json::to_string(&sample()?).expect("json");
        std::fs::write(&p, &text[..text.len() / 2]).expect("write");
        assert!(CocoDataset::read(&p).is_err());
        std::fs::write(&p, r#"{"images": 5, "annotations": [], "categories": []}"#).expect("write");
        assert!(CocoDataset::read(&p).is_err());
        // Ids that appear twice are refused with both places, for annotations, images and categories.
        let mut ds = sample()?;
        let mut again = ds.annotations[0].clone();
        again.category_id = 1;
        ds.annotations.push(again);
        ds.write(&p)?;
        let err = CocoDataset::read(&p).expect_err("duplicate annotation").to_string();
        assert!(err.contains("bad.json") && err.contains("annotations[0] and annotations[1]"), "{err}");
        let mut ds = sample()?;
        ds.categories[1].id = 1;
        ds.annotations[0].category_id = 1;
        ds.write(&p)?;
        let err = CocoDataset::read(&p).expect_err("duplicate category").to_string();
        assert!(err.contains("id 1 appears twice, categories[0] and categories[1]"), "{err}");
        let mut ds = sample()?;
        ds.images.push(ds.images[0].clone());
        ds.write(&p)?;
        let err = CocoDataset::read(&p).expect_err("duplicate image").to_string();
        assert!(err.contains("images[0] and images[1]"), "{err}");
        Ok(())
    }
}
