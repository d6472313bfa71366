//! Folders of RGB-D frames, one folder a frame, as the `bin` and `rgbd` fixtures write them and as a recording is
//! exported: `depth.png` (16-bit) and, where present, `color.png`, `intrinsics.json`, `labels.png`,
//! `scene.json` (a fixture's truth, with each instance's class) and `roi.png` (the workspace). The one walker of
//! that layout: the cloud, extraction and few-shot segmentation pipelines all read frames through it.

use std::path::{Path, PathBuf};

use crate::{Error, Result};

/// The depth image that makes a folder a frame.
pub const DEPTH_FILE: &str = "depth.png";

/// The files of one frame folder; each optional file is `Some` only when it exists.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FrameFiles {
    /// The folder's name (`scene_0001`).
    pub name: String,
    /// The folder.
    pub dir: PathBuf,
    /// `depth.png`.
    pub depth: PathBuf,
    /// `color.png`, registered to the depth.
    pub color: Option<PathBuf>,
    /// `intrinsics.json` (Open3D layout).
    pub intrinsics: Option<PathBuf>,
    /// `labels.png` (16-bit instance ids).
    pub labels: Option<PathBuf>,
    /// `scene.json` (a fixture's truth).
    pub scene: Option<PathBuf>,
    /// `roi.png` (the workspace mask).
    pub roi: Option<PathBuf>,
}

impl FrameFiles {
    /// The files of the frame folder `dir` (which must hold a `depth.png`).
    ///
    /// # Errors
    /// [`Error::Malformed`] when `dir` has no `depth.png`.
    pub fn of(dir: &Path) -> Result<Self> {
        let depth = dir.join(DEPTH_FILE);
        if !depth.is_file() {
            return Err(Error::malformed(dir, format!("not a frame folder: no {DEPTH_FILE}")));
        }
        let present = |name: &str| Some(dir.join(name)).filter(|p| p.is_file());
        Ok(FrameFiles {
            name: dir
                .file_name()
                .map_or_else(|| dir.display().to_string(), |n| n.to_string_lossy().into_owned()),
            dir: dir.to_path_buf(),
            depth,
            color: present("color.png"),
            intrinsics: present("intrinsics.json"),
            labels: present("labels.png"),
            scene: present("scene.json"),
            roi: present("roi.png"),
        })
    }
}

/// The frames under `paths`, in order: a path that is a frame folder is one frame; otherwise its subfolders that
/// are frame folders, sorted by name.
///
/// # Errors
/// [`Error::Io`] for a path that cannot be listed; [`Error::Malformed`] for one with no frame in it or below it.
pub fn list_frames(paths: &[PathBuf]) -> Result<Vec<FrameFiles>> {
    let mut out = Vec::new();
    for p in paths {
        if p.join(DEPTH_FILE).is_file() {
            out.push(FrameFiles::of(p)?);
            continue;
        }
        let entries = std::fs::read_dir(p).map_err(|source| Error::Io { path: p.clone(), source })?;
        let mut dirs: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|d| d.join(DEPTH_FILE).is_file())
            .collect();
        if dirs.is_empty() {
            return Err(Error::malformed(p, format!("no frame folders (folders with a {DEPTH_FILE}) in it")));
        }
        dirs.sort();
        for d in dirs {
            out.push(FrameFiles::of(&d)?);
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_found_in_order_with_their_optional_files() {
        let tmp = tempfile::tempdir().unwrap();
        for (name, files) in [
            ("b", &["depth.png", "color.png"][..]),
            ("a", &["depth.png", "labels.png"]),
            ("c", &["color.png"]),
        ] {
            let d = tmp.path().join(name);
            std::fs::create_dir_all(&d).unwrap();
            for f in files {
                std::fs::write(d.join(f), b"x").unwrap();
            }
        }
        let frames = list_frames(&[tmp.path().to_path_buf()]).unwrap();
        let names: Vec<&str> = frames.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["a", "b"], "c has no depth.png");
        assert!(frames[0].labels.is_some() && frames[0].color.is_none());
        assert!(frames[1].color.is_some() && frames[1].labels.is_none() && frames[1].intrinsics.is_none());
        // One frame folder given directly is that frame.
        let one = list_frames(&[tmp.path().join("b")]).unwrap();
        assert_eq!(one.len(), 1);
        assert_eq!(one[0].name, "b");
        // A folder without frames, and one that does not exist, are named in the error.
        let e = list_frames(&[tmp.path().join("c")]).unwrap_err().to_string();
        assert!(e.contains("no frame folder"), "{e}");
        let e = list_frames(&[tmp.path().join("missing")]).unwrap_err().to_string();
        assert!(e.contains("missing"), "{e}");
    }
}
