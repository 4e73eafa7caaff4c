//! Keyframes of a video: which of its frames a map is built from, and `build` from a video.
//!
//! Consecutive frames of a 25 fps dive overlap by most of their area; registering all of them
//! would cost 25 registrations a second of video for nothing. [`select`] decodes every frame
//! of the range ([`VideoReader`], one frame in memory at a time), tracks each against the
//! previous one with the navigation tracker ([`Tracker`]: a similarity at a coarse pyramid
//! level, a fraction of a registration's cost), chains the motions back to the last kept
//! frame, and keeps a frame once its overlap with that frame falls below the target: the
//! paper's frames at a fixed overlap. The last frame of the range is kept too, so the map
//! reaches the end of what was asked. Where the tracker is lost the frame is kept (its
//! overlap is unknown; keeping it is the side that cannot lose the map). With
//! [`KeyframeRule::Every`] every n-th frame is kept instead, untracked.
//!
//! [`build_from_video`] is `mosaicnav build DIVE.mp4`: everything checkable is checked before
//! the device is used ([`preflight`]), the output is staged and locked as for frame files,
//! the kept frames are written losslessly (PNG) into the staging folder, where the build's
//! later stages read them again, and removed before the map is committed; map.json records
//! the video as each frame's `path` and its time `t`.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use crate::geometry::{Homography, image_corners, transfer};
use crate::gpu::GpuContext;
use crate::mosaic::build::{BuildError, BuildOptions, BuildSummary, FrameOrigins, build_staged};
use crate::mosaic::map::MAP_OUTPUT;
use crate::mosaic::topology::overlap_fraction;
use crate::nav::{NavError, TrackStep, Tracker, TrackerConfig};
use crate::output::StagedDir;
use crate::progress::Progress;
use crate::raster::RasterError;
use crate::video::{DecodeReport, TimeRange, VideoError, VideoFrame, VideoInfo, VideoReader};

/// The overlap with the last kept frame below which a frame is kept, by default: 60 %, the
/// forward overlap surveys are flown at, and ample for registration.
pub const DEFAULT_OVERLAP: f64 = 0.6;

/// How keyframes are chosen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum KeyframeRule {
    /// Every n-th frame (0, n, 2n, …), untracked.
    Every(usize),
    /// A frame whose overlap with the last kept one (fraction of the frame's area, in (0, 1))
    /// falls below this.
    Overlap(f64),
}

impl Default for KeyframeRule {
    fn default() -> Self {
        KeyframeRule::Overlap(DEFAULT_OVERLAP)
    }
}

impl KeyframeRule {
    /// Refuses `Every(0)` and an overlap outside (0, 1).
    pub fn validate(&self) -> Result<(), KeyframeError> {
        match *self {
            KeyframeRule::Every(0) => Err(KeyframeError::BadRule(
                "--every must be at least 1 (every frame)".into(),
            )),
            KeyframeRule::Overlap(f) if !(f > 0.0 && f < 1.0) => Err(KeyframeError::BadRule(
                format!("--overlap {f} must be a fraction strictly between 0 and 1"),
            )),
            _ => Ok(()),
        }
    }

    fn describe(&self) -> String {
        match self {
            KeyframeRule::Every(n) => format!("every {n}"),
            KeyframeRule::Overlap(f) => format!("overlap {f}"),
        }
    }
}

/// Errors of choosing keyframes and building from a video.
#[derive(Debug, thiserror::Error)]
pub enum KeyframeError {
    /// `--every` / `--overlap` out of range.
    #[error("{0}")]
    BadRule(String),
    /// Not exactly one video given.
    #[error("{0}")]
    Inputs(String),
    /// The video could not be read.
    #[error(transparent)]
    Video(#[from] VideoError),
    /// The tracker failed outright (a device error).
    #[error(transparent)]
    Nav(#[from] NavError),
    /// A kept frame could not be written.
    #[error(transparent)]
    Raster(#[from] RasterError),
    /// The build failed.
    #[error(transparent)]
    Build(#[from] BuildError),
}

/// What the selection did.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct SelectionCounts {
    /// Frames decoded in the range.
    pub decoded: usize,
    /// Frames tracked against their predecessor (0 with `Every`).
    pub tracked: usize,
    /// Frames kept.
    pub kept: usize,
    /// Frames kept because the tracker was lost on them.
    pub kept_lost: usize,
}

/// The overlap of a frame with the last kept one, `h` its pixels → the kept frame's, both
/// `w × h` pixels: the shared area as a fraction of the frame's.
pub fn overlap_with(h: &Homography, w: usize, hgt: usize) -> f64 {
    let rect = image_corners(w as f64, hgt as f64);
    let mapped: Option<Vec<_>> = rect.iter().map(|c| transfer(h, c)).collect();
    mapped.map_or(0.0, |m| overlap_fraction(&rect, &m))
}

/// Decodes `reader`'s frames and hands the kept ones to `keep`, in order (see the module's
/// rule). Returns the counts; the caller ends the reader ([`VideoReader::finish`]).
pub fn select(
    ctx: &GpuContext,
    reader: &mut VideoReader,
    rule: KeyframeRule,
    progress: &dyn Progress,
    mut keep: impl FnMut(VideoFrame) -> Result<(), KeyframeError>,
) -> Result<SelectionCounts, KeyframeError> {
    rule.validate()?;
    let info = reader.info().clone();
    let expected = match (info.listed_frames, info.duration_s, info.frame_rate) {
        (Some(n), _, _) => n,
        (None, Some(d), Some(r)) => (d * r).round() as u64,
        _ => 0,
    };
    progress.start("decode and select", expected);
    let mut counts = SelectionCounts::default();
    let mut tracker = match rule {
        KeyframeRule::Overlap(_) => Some(Tracker::new(ctx, TrackerConfig::default())?),
        KeyframeRule::Every(_) => None,
    };
    // The motion current → last kept frame, and the last frame not kept (kept at the end).
    let mut to_kept = Homography::identity();
    let mut pending: Option<VideoFrame> = None;
    while let Some(frame) = reader.next_frame()? {
        counts.decoded += 1;
        progress.step(counts.decoded as u64);
        let kept = match (rule, tracker.as_mut()) {
            (KeyframeRule::Overlap(target), Some(tracker)) => {
                let step = tracker.track(ctx, &frame.rgb.to_grey())?;
                counts.tracked += 1;
                match step.motion() {
                    Some(m) => {
                        to_kept *= m;
                        overlap_with(&to_kept, frame.rgb.width, frame.rgb.height) < target
                    }
                    None => {
                        if matches!(step, TrackStep::Lost { .. }) {
                            counts.kept_lost += 1;
                        }
                        true
                    }
                }
            }
            (KeyframeRule::Every(n), _) => frame.number % n == 0,
            (KeyframeRule::Overlap(_), None) => true,
        };
        if kept {
            log::debug!("keyframe {} at {:.3} s", counts.kept, frame.t);
            to_kept = Homography::identity();
            pending = None;
            counts.kept += 1;
            keep(frame)?;
        } else if matches!(rule, KeyframeRule::Overlap(_)) {
            pending = Some(frame);
        }
    }
    if let Some(last) = pending {
        counts.kept += 1;
        keep(last)?;
    }
    progress.finish();
    Ok(counts)
}

/// A video to build from.
#[derive(Clone, Debug, PartialEq)]
pub struct VideoInput {
    /// The part of the video read.
    pub range: TimeRange,
    /// How keyframes are chosen.
    pub rule: KeyframeRule,
}

/// The video side of a build from a video.
#[derive(Clone, Debug, Serialize)]
pub struct VideoReport {
    /// What ffprobe said of the video.
    pub info: VideoInfo,
    /// The range read.
    pub range: TimeRange,
    /// The keyframe rule, in words ("overlap 0.6", "every 5").
    pub rule: String,
    /// Decoded, tracked and kept frames.
    pub frames: SelectionCounts,
    /// How the decode ended (a damaged video is built from what decoded, and said here).
    pub decode: DecodeReport,
    /// Wall time of decoding and selection, seconds.
    pub seconds: f64,
}

/// What `build --json` prints for a video: the build's summary and the video's report.
#[derive(Clone, Debug, Serialize)]
pub struct VideoBuildSummary {
    /// The build.
    #[serde(flatten)]
    pub build: BuildSummary,
    /// The video.
    pub video: VideoReport,
}

/// The one video of `opts.inputs`.
fn the_video(opts: &BuildOptions) -> Result<&Path, KeyframeError> {
    match &opts.inputs[..] {
        [v] => Ok(v),
        _ => Err(KeyframeError::Inputs(format!(
            "give one video, alone (got {} inputs): a map is built from one video or from \
             image files",
            opts.inputs.len()
        ))),
    }
}

/// Every check of a build from a video that needs no device: the settings, the calibration
/// (against the video's frame size), the video (readable, a video stream, frame size within
/// limits) and the output folder. Returns the video's description.
pub fn preflight(opts: &BuildOptions, video: &VideoInput) -> Result<VideoInfo, KeyframeError> {
    video.range.validate()?;
    video.rule.validate()?;
    let path = the_video(opts)?;
    let calib = crate::mosaic::build::preflight_settings(opts)?;
    let info = crate::video::probe(path)?;
    if let Some(c) = &calib {
        c.check_frames(info.width as usize, info.height as usize)
            .map_err(BuildError::from)?;
    }
    crate::output::preflight(&opts.out, opts.force, &MAP_OUTPUT, &inputs(opts, path))
        .map_err(BuildError::from)?;
    if let Some(tiles) = &opts.tiles {
        // The tile folder may not be, hold or sit inside the video or the map folder.
        let mut others: Vec<&Path> = inputs(opts, path);
        others.retain(|p| *p != tiles.as_path());
        others.push(&opts.out);
        crate::output::preflight(tiles, opts.force, &crate::mosaic::xyz::XYZ_OUTPUT, &others)
            .map_err(BuildError::from)?;
    }
    Ok(info)
}

fn inputs<'a>(opts: &'a BuildOptions, video: &'a Path) -> Vec<&'a Path> {
    // The tile folder is another output: the map folder may neither be nor hold it.
    std::iter::once(video)
        .chain(opts.calib.as_deref())
        .chain(opts.tiles.as_deref())
        .collect()
}

/// `mosaicnav build DIVE.mp4`: keyframes chosen by `video.rule` from `video.range` of the one
/// video in `opts.inputs`, and the map built from them into `opts.out` (see the module).
pub fn build_from_video(
    ctx: &GpuContext,
    opts: &BuildOptions,
    video: &VideoInput,
    progress: &dyn Progress,
) -> Result<VideoBuildSummary, KeyframeError> {
    let t0 = Instant::now();
    preflight(opts, video)?;
    let path = the_video(opts)?;
    let calib = crate::mosaic::build::preflight_settings(opts)?;
    let staged = StagedDir::begin(&opts.out, opts.force, &MAP_OUTPUT, &inputs(opts, path))
        .map_err(BuildError::from)?;
    let scratch = staged.path().join("keyframes");
    std::fs::create_dir(&scratch).map_err(|source| BuildError::Io {
        path: scratch.clone(),
        source,
    })?;
    let mut reader = VideoReader::open(path, video.range)?;
    let info = reader.info().clone();
    let mut paths: Vec<PathBuf> = Vec::new();
    let mut times = Vec::new();
    let frames = select(ctx, &mut reader, video.rule, progress, |f| {
        let p = scratch.join(format!("frame_{:06}.png", paths.len()));
        f.rgb.save_png(&p)?;
        paths.push(p);
        times.push(f.t);
        Ok(())
    })?;
    let decode = reader.finish()?;
    let seconds = t0.elapsed().as_secs_f64();
    let origins = FrameOrigins {
        source: path.display().to_string(),
        times,
        scratch,
    };
    let build = build_staged(
        ctx,
        opts,
        staged,
        &paths,
        calib,
        Some(&origins),
        t0,
        progress,
    )?;
    Ok(VideoBuildSummary {
        build,
        video: VideoReport {
            info,
            range: video.range,
            rule: video.rule.describe(),
            frames,
            decode,
            seconds,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::similarity;

    #[test]
    fn overlap_of_a_shifted_frame_is_the_shared_strip() {
        // 100 × 80 frame shifted 40 px along x: 60 % of it stays (corners at 0..99: the
        // footprint is 99 px wide, so 59 / 99 of it, to rounding of the corner convention).
        let h = similarity(1.0, 0.0, 40.0, 0.0);
        let o = overlap_with(&h, 100, 80);
        assert!((o - 59.0 / 99.0).abs() < 1e-9, "{o}");
        assert!((overlap_with(&Homography::identity(), 100, 80) - 1.0).abs() < 1e-12);
        assert_eq!(
            overlap_with(&similarity(1.0, 0.0, 500.0, 0.0), 100, 80),
            0.0
        );
    }

    #[test]
    fn rules_out_of_range_are_refused() {
        assert!(KeyframeRule::Every(0).validate().is_err());
        assert!(KeyframeRule::Every(3).validate().is_ok());
        for f in [0.0, 1.0, -0.5, f64::NAN] {
            assert!(KeyframeRule::Overlap(f).validate().is_err(), "{f}");
        }
        assert!(KeyframeRule::Overlap(0.6).validate().is_ok());
    }
}
