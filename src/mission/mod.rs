//! The mission: what a vehicle runs to fly through goals on the mosaic (paper sections IV
//! and V), with nothing in it that only a simulator could know.
//!
//! A vehicle flying on the mosaic is, per frame: a frame and the time it was taken → a pose
//! source (the localizer of [`crate::nav`]) → the controller of [`crate::control`] → a
//! thruster command. This module is that loop and what it needs, written against three small
//! traits so that the same code flies the simulator and a real vehicle:
//! - [`Camera`]: the next frame and its timestamp;
//! - [`PoseSource`]: frames to frame → mosaic homographies. It never sees ground truth: the
//!   vision source ([`VisionPoseSource`]) is the system itself, and a truth-based stand-in
//!   (the simulator's) has to bring its truth from outside;
//! - [`Thrusters`]: applies a command.
//!
//! A real camera and thruster driver is one impl each; the simulator ([`crate::sim::mission`])
//! implements both over its rendered world and vehicle dynamics, and keeps everything that
//! needs the truth (scoring, the valid-region check) to itself.
//!
//! - [`spec`]: what to fly ([`MissionSpec`]).
//! - [`route`]: the map's metric geometry, the start, every leg planned before the first
//!   frame ([`prepare`]); clicked-like goals for demos ([`clicked_goals`]).
//! - [`runner`]: the per-frame step and the loop ([`Runner`]).
//! - [`vision`]: the vision localizer as the mission's pose source.
//!
//! Uses `nav`, `control`, `plan` (through `control`'s route planner), `mosaic::map` and
//! `geometry`; `sim` uses it, nothing earlier in the pipeline does.

pub mod route;
pub mod runner;
pub mod spec;
pub mod vision;

use std::path::PathBuf;

pub use route::{Prepared, clicked_goals, prepare, prepare_start};
pub use runner::{Flow, Runner, Step, frame_count};
pub use spec::MissionSpec;
pub use vision::VisionPoseSource;

use crate::control::{ControlError, ThrusterCommand};
use crate::mosaic::map::MapError;
use crate::nav::{Estimate, Prior};
use crate::raster::GreyImage;

/// Errors of a mission.
#[derive(Debug, thiserror::Error)]
pub enum MissionError {
    /// The map has no metric description (camera, metres per pixel, mosaic → floor).
    #[error(
        "map {path} is not metric: {why}. A mission flies in metres over the world the map was \
         made from, so the map needs its camera, metres per pixel and mosaic → floor homography \
         (`mosaicnav build` with a calibrated camera and altitude writes them)"
    )]
    NotMetric {
        /// The map folder.
        path: PathBuf,
        /// What is missing, in words.
        why: String,
    },
    /// The map does not fit the world the mission flies over.
    #[error("map {path} does not fit this world: {why}")]
    WrongWorld {
        /// The map folder.
        path: PathBuf,
        /// Why, in words.
        why: String,
    },
    /// The spec names no goal.
    #[error("bad mission: no goals given")]
    NoGoals,
    /// The duration is not in (0, 86400] s.
    #[error("bad mission: duration {seconds} s must be in (0, 86400]")]
    BadDuration {
        /// The duration given, seconds.
        seconds: f64,
    },
    /// The camera rate is not in [1, 60] Hz.
    #[error("bad mission: camera rate {hz} Hz must be in [1, 60]")]
    BadCameraRate {
        /// The rate given, Hz.
        hz: f64,
    },
    /// Goals were asked of an empty valid region, or none were asked.
    #[error("bad mission: no valid region (or no goals asked) to place goals in")]
    NoGoalRegion,
    /// No point of the valid region keeps the asked clearance from its border.
    #[error("bad mission: no point of the valid region has {clearance_m} m clearance for a goal")]
    NoClearGoal {
        /// The clearance asked, metres.
        clearance_m: f64,
    },
    /// The map's reference frame centre falls outside the mosaic, so there is no start.
    #[error("bad mission: the reference frame's centre is not on the mosaic")]
    ReferenceOffMosaic,
    /// The map has no reference frame and the spec gives no start.
    #[error("bad mission: the map has no reference frame to start from: give a start")]
    NoStart,
    /// The simulated camera renders frames of another size than the map's camera.
    #[error(
        "bad mission: the scene renders {}×{} frames but the map's camera is {}×{}",
        scene[0], scene[1], camera[0], camera[1]
    )]
    SceneSize {
        /// The scene's frame size `[width, height]`, pixels.
        scene: [u32; 2],
        /// The map camera's frame size `[width, height]`, pixels.
        camera: [u32; 2],
    },
    /// A truth map's downsampling, radius or altitude is out of range.
    #[error(
        "bad mission: truth map needs downsample ≥ 1, a radius > 0 and an altitude > 0 (got \
         {downsample}, {radius_m} m, {altitude_m} m)"
    )]
    BadTruthMap {
        /// Downsampling factor given.
        downsample: usize,
        /// Radius given, metres.
        radius_m: f64,
        /// Altitude given, metres.
        altitude_m: f64,
    },
    /// A truth map would be under 8 px a side.
    #[error("bad mission: truth map of {width}×{height} px is too small")]
    TruthMapTooSmall {
        /// Its width, pixels.
        width: usize,
        /// Its height, pixels.
        height: usize,
    },
    /// The pose source failed.
    #[error("the pose source failed at t = {t:.2} s: {why}")]
    Source {
        /// Mission time of the failure, seconds.
        t: f64,
        /// Why, in words.
        why: String,
    },
    /// The camera or the thrusters failed (a driver's own error, shown as it is).
    #[error(transparent)]
    Device(Box<dyn std::error::Error + Send + Sync>),
    /// The controller refused (a route, a goal).
    #[error(transparent)]
    Control(#[from] ControlError),
    /// The map could not be read.
    #[error(transparent)]
    Map(#[from] MapError),
}

/// A frame and the time it was taken, seconds since the mission started.
#[derive(Clone, Debug)]
pub struct Frame {
    /// Time it was taken, seconds since the mission started.
    pub t: f64,
    /// The frame, grey in [0, 1].
    pub image: GreyImage,
}

/// Where frames come from.
pub trait Camera {
    /// The nominal time between frames, s: the controller's time step.
    fn period_s(&self) -> f64;
    /// The next frame, or `None` when the camera has no more.
    fn next_frame(&mut self) -> Result<Option<Frame>, MissionError>;
}

/// Where commands go.
pub trait Thrusters {
    /// Sends `command` to the thrusters.
    fn apply(&mut self, command: &ThrusterCommand) -> Result<(), MissionError>;
}

/// Turns frames into pose estimates; runs on every frame. It sees frames only.
pub trait PoseSource {
    /// A short name for the summary ("truth", "vision").
    fn name(&self) -> String;
    /// Starts (or restarts) localization near `prior`.
    fn start(&mut self, prior: &Prior);
    /// The estimate for the frame taken at `t` seconds.
    fn push(&mut self, t: f64, frame: &GreyImage) -> Result<Estimate, MissionError>;
}
