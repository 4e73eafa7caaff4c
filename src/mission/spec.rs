//! What to fly: the goals, how long, at which camera rate, from where, with which
//! controller. Everything here is known before take-off on a real vehicle as in simulation;
//! the simulator adds its own world, vehicle and optics beside it
//! ([`crate::sim::mission::SimSpec`]).

use crate::control::ControllerConfig;

/// What to fly and how.
#[derive(Clone, Debug, PartialEq)]
pub struct MissionSpec {
    /// Goals in mosaic pixels (x right, y down), in order.
    pub goals: Vec<[f64; 2]>,
    /// Time limit, s.
    pub duration_s: f64,
    /// Stop once every goal is docked (else fly until `duration_s`, holding the last goal).
    pub stop_when_done: bool,
    /// Camera (and tracker) rate, Hz.
    pub camera_hz: f64,
    /// Start: the image centre's mosaic pixel and the heading (rad, floor frame); default
    /// the map's reference frame.
    pub start_px: Option<[f64; 2]>,
    /// Start heading, radians in the floor frame; `None`: the reference frame's.
    pub start_heading_rad: Option<f64>,
    /// The controller's tuning.
    pub controller: ControllerConfig,
}

impl Default for MissionSpec {
    /// The paper's seven minutes at a 10 Hz camera (the paper tracked at about 7 Hz).
    fn default() -> Self {
        Self {
            goals: Vec::new(),
            duration_s: 420.0,
            stop_when_done: false,
            camera_hz: 10.0,
            start_px: None,
            start_heading_rad: None,
            controller: ControllerConfig::default(),
        }
    }
}
