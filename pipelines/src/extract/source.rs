//! Where `extract`'s frames come from, read on their own thread: a folder of frame folders, one frame's files,
//! a folder watched for new frame folders, or an RGB-D MCAP recording replayed at its own rate or as fast as
//! possible.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};
use std::sync::mpsc::{SyncSender, TrySendError};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use heapscan_pointcloud::frames::list_frames;
use heapscan_pointcloud::ros2::rgbd::{RgbdRecording, RgbdTopics};
use heapscan_pointcloud::{CameraIntrinsics, ColorImage, DepthImage, DepthPngOptions};

use crate::{Error, Result};

/// Where the frames come from.
#[derive(Debug, Clone, PartialEq)]
pub enum FrameSource {
    /// A folder of frame folders, each with `color.png`, `depth.png` and `intrinsics.json` (the `rgbd` fixtures'
    /// layout; `color.png` only where the colour is used), in name order.
    Folder(PathBuf),
    /// One frame.
    Files {
        /// Colour frame registered to the depth.
        color: PathBuf,
        /// 16-bit depth PNG.
        depth: PathBuf,
        /// Intrinsics (Open3D JSON or ROS camera_info YAML) of the depth frame.
        intrinsics: PathBuf,
    },
    /// A folder whose frame folders are taken as they appear (in name order within one look): those there at
    /// the start first, then each new one once its three files read whole.
    Watch {
        /// The folder.
        dir: PathBuf,
        /// How often it is looked at.
        poll: Duration,
        /// Stop when no new frame has come for this long (`None`: run until stopped).
        idle_exit: Option<Duration>,
    },
    /// An RGB-D recording ([`heapscan_pointcloud::ros2::rgbd`]: colour and registered depth `Image`s and the
    /// depth's `CameraInfo`, as a RealSense ROS 2 driver records them).
    Mcap {
        /// The file.
        path: PathBuf,
        /// Topics (`None` fields: found by their types and encodings).
        topics: RgbdTopics,
        /// Replay speed against the recording's clock (1.0: its own rate); `None`: as fast as frames are
        /// processed. At a set rate a frame that comes while the detector is still busy is skipped, as a
        /// live camera's would be.
        rate: Option<f64>,
    },
}

impl FrameSource {
    /// Rejects nonsense before any work starts.
    ///
    /// # Errors
    /// [`Error::InvalidOption`] naming the option.
    pub fn validate(&self) -> Result<()> {
        match self {
            FrameSource::Watch { poll, .. } if poll.is_zero() || *poll > Duration::from_secs(60) => {
                Err(Error::option("poll", format!("{poll:?}: must be between 1 ms and 60 s")))
            }
            FrameSource::Mcap { rate: Some(r), .. } if !(r.is_finite() && *r > 0.0 && *r <= 1000.0) => {
                Err(Error::option("rate", format!("{r}: must be a speed in (0, 1000]")))
            }
            _ => Ok(()),
        }
    }

    /// Whether frames come at a pace of their own (a watched folder or a timed replay), so that the reader must
    /// never wait for the detector.
    pub fn is_live(&self) -> bool {
        matches!(self, FrameSource::Watch { .. } | FrameSource::Mcap { rate: Some(_), .. })
    }
}

/// One frame read and checked: intrinsics, colour and depth.
pub(crate) struct LoadedFrame {
    pub name: String,
    /// What a bad intrinsics file is named by.
    pub intrinsics_path: PathBuf,
    pub k: CameraIntrinsics,
    /// The colour frame, where one is read.
    pub color: Option<ColorImage>,
    pub depth: DepthImage,
    /// When reading it began.
    pub read_at: Instant,
    /// Its time (ns since the epoch): the recording's stamp, or the clock when it was read.
    pub time_ns: u64,
}

struct FrameFiles {
    name: String,
    color: Option<PathBuf>,
    depth: PathBuf,
    intrinsics: PathBuf,
}

fn now_ns() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

fn read_files(f: &FrameFiles, depth_options: &DepthPngOptions) -> Result<LoadedFrame> {
    let read_at = Instant::now();
    let k = CameraIntrinsics::read(&f.intrinsics)?;
    let color = match &f.color {
        Some(p) => {
            let color = ColorImage::read(p)?;
            k.check_image_size(color.width(), color.height(), &p.display().to_string())?;
            Some(color)
        }
        None => None,
    };
    let depth = DepthImage::read_png_for(&f.depth, depth_options, &k)?;
    Ok(LoadedFrame {
        name: f.name.clone(),
        intrinsics_path: f.intrinsics.clone(),
        k,
        color,
        depth,
        read_at,
        time_ns: now_ns(),
    })
}

/// The frame folders of `dir` with depth and intrinsics, and with a colour frame when `color` asks for one.
fn complete_frames(dir: &Path, color: bool) -> Result<Vec<FrameFiles>> {
    Ok(list_frames(std::slice::from_ref(&dir.to_path_buf()))?
        .into_iter()
        .filter(|f| !color || f.color.is_some())
        .filter_map(|f| {
            let color = if color { f.color } else { None };
            Some(FrameFiles { name: f.name, color, depth: f.depth, intrinsics: f.intrinsics? })
        })
        .collect())
}

/// Checks what can be checked before work starts: the folder, file or recording exists and holds frames.
/// Returns the recording read (for [`FrameSource::Mcap`]) and the number of frames where it is known.
///
/// # Errors
/// [`Error::BadInput`] naming what is missing; a recording that cannot be read.
pub(crate) fn check(
    source: &FrameSource,
    depth_scale: f32,
    color: bool,
) -> Result<(Option<RgbdRecording>, Option<usize>)> {
    source.validate()?;
    match source {
        FrameSource::Folder(dir) => {
            let n = complete_frames(dir, color)?.len();
            if n == 0 {
                let files = if color { "color.png, depth.png" } else { "depth.png" };
                return Err(Error::bad_input(
                    dir,
                    format!("no frame folders with {files} and intrinsics.json"),
                ));
            }
            Ok((None, Some(n)))
        }
        FrameSource::Files { .. } => Ok((None, Some(1))),
        FrameSource::Watch { dir, .. } => {
            if !dir.is_dir() {
                return Err(Error::bad_input(dir, "is not a folder to watch"));
            }
            Ok((None, None))
        }
        FrameSource::Mcap { path, topics, .. } => {
            let rec = RgbdRecording::read(path, topics, depth_scale)?;
            let n = rec.frames.len();
            Ok((Some(rec), Some(n)))
        }
    }
}

/// Sends frames until the source ends, `max_frames` have been sent, a frame fails to read (sent as the error)
/// or the receiver hangs up. Returns the frames a live source skipped because the detector was busy.
pub(crate) fn read_frames(
    source: &FrameSource,
    recording: Option<RgbdRecording>,
    color: bool,
    depth_options: &DepthPngOptions,
    max_frames: Option<u64>,
    tx: &SyncSender<Result<LoadedFrame>>,
) -> u64 {
    let mut sent = 0u64;
    let mut skipped = 0u64;
    let live = source.is_live();
    // Sends one frame; false when reading must stop.
    let mut send = |frame: Result<LoadedFrame>| -> bool {
        let failed = frame.is_err();
        if live && !failed {
            match tx.try_send(frame) {
                Ok(()) => sent += 1,
                Err(TrySendError::Full(_)) => skipped += 1,
                Err(TrySendError::Disconnected(_)) => return false,
            }
        } else {
            if tx.send(frame).is_err() {
                return false;
            }
            sent += 1;
        }
        !failed && max_frames.is_none_or(|m| sent < m)
    };
    match source {
        FrameSource::Folder(dir) => {
            let frames = match complete_frames(dir, color) {
                Ok(f) => f,
                Err(e) => {
                    send(Err(e));
                    return 0;
                }
            };
            for f in &frames {
                if !send(read_files(f, depth_options)) {
                    break;
                }
            }
        }
        FrameSource::Files { color: c, depth, intrinsics } => {
            let f = FrameFiles {
                name: "frame".into(),
                color: Some(c.clone()),
                depth: depth.clone(),
                intrinsics: intrinsics.clone(),
            };
            send(read_files(&f, depth_options));
        }
        FrameSource::Watch { dir, poll, idle_exit } => {
            watch(dir, *poll, *idle_exit, color, depth_options, &mut send);
        }
        FrameSource::Mcap { path, rate, .. } => {
            let Some(rec) = recording else { return 0 };
            let start = Instant::now();
            let t0 = rec.frames.first().map_or(0, |f| f.time_ns);
            for (i, f) in rec.frames.iter().enumerate() {
                if let Some(r) = rate {
                    let due = start + Duration::from_secs_f64((f.time_ns - t0) as f64 / 1e9 / r);
                    std::thread::sleep(due.saturating_duration_since(Instant::now()));
                }
                let read_at = Instant::now();
                let frame = rec.frame(f).map_err(Error::from).map(|(k, c, depth)| LoadedFrame {
                    name: format!("frame_{i:06}"),
                    intrinsics_path: path.clone(),
                    k,
                    color: Some(c),
                    depth,
                    read_at,
                    time_ns: f.time_ns,
                });
                if !send(frame) {
                    break;
                }
            }
        }
    }
    skipped
}

/// A frame folder is retried on later looks this many times while its files do not read whole (still being
/// written), then reported.
const WATCH_RETRIES: u32 = 20;

fn watch(
    dir: &Path,
    poll: Duration,
    idle_exit: Option<Duration>,
    color: bool,
    depth_options: &DepthPngOptions,
    send: &mut dyn FnMut(Result<LoadedFrame>) -> bool,
) {
    let mut done: BTreeSet<String> = BTreeSet::new();
    let mut attempts: BTreeMap<String, u32> = BTreeMap::new();
    let mut last_new = Instant::now();
    loop {
        let frames = match complete_frames(dir, color) {
            Ok(f) => f,
            // A folder that can be read but holds no frame yet.
            Err(_) if std::fs::read_dir(dir).is_ok() => Vec::new(),
            Err(e) => {
                send(Err(e));
                return;
            }
        };
        let new: Vec<&FrameFiles> = frames.iter().filter(|f| !done.contains(&f.name)).collect();
        for f in new {
            match read_files(f, depth_options) {
                Ok(frame) => {
                    done.insert(f.name.clone());
                    last_new = Instant::now();
                    if !send(Ok(frame)) {
                        return;
                    }
                }
                Err(e) => {
                    let n = attempts.entry(f.name.clone()).or_insert(0);
                    *n += 1;
                    if *n > WATCH_RETRIES {
                        send(Err(e));
                        return;
                    }
                }
            }
        }
        if idle_exit.is_some_and(|t| last_new.elapsed() >= t) {
            return;
        }
        std::thread::sleep(poll);
    }
}
