//! The closed loop, one frame at a time: the frame (with its time) → the pose source → the
//! controller → the thrusters. The same step flies the simulator and a vehicle; what is
//! recorded about a step (and how it is scored) is the caller's, through the `on_step`
//! callback of [`Runner::fly`], which also says whether to go on ([`Flow`]): an operator's
//! stop ends the loop between two frames.

use super::{Camera, Frame, MissionError, MissionSpec, PoseSource, Prepared, Thrusters};
use crate::control::{ControlStep, Controller, Mounting, RouteEvent, ServoGeometry, VehicleModel};
use crate::geometry::Homography;
use crate::nav::{Estimate, Prior};

/// Frames a mission of `duration_s` takes at one frame every `period_s`: the frames at
/// `0, period, 2·period, …` up to the duration.
pub fn frame_count(duration_s: f64, period_s: f64) -> usize {
    (duration_s / period_s).floor() as usize + 1
}

/// What one step did.
#[derive(Clone, Debug)]
pub struct Step {
    /// The frame's index since the mission started.
    pub index: usize,
    /// Its time, seconds since the mission started.
    pub t: f64,
    /// The pose source's answer.
    pub estimate: Estimate,
    /// The homography the controller was given: the estimate's when it is usable.
    pub h_used: Option<Homography>,
    /// The controller's output (the thrusters were given `control.command`).
    pub control: ControlStep,
    /// The waypoints of a leg planned at this step (`RouteEvent::Planned`).
    pub leg: Option<Vec<[f64; 2]>>,
}

/// Whether the loop goes on after a step.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Flow {
    /// Take the next frame.
    Continue,
    /// End the mission now (an operator's stop): what was flown is the record.
    Stop,
}

/// The mission's controller and what it flies (see the module docs).
pub struct Runner {
    controller: Controller,
    stop_when_done: bool,
}

impl Runner {
    /// A runner for `spec` over the route `prep` (from [`super::prepare`]), for a vehicle
    /// whose camera sits at `mounting` and whose thrusters and hull `model` describes.
    pub fn new(
        prep: &Prepared,
        spec: &MissionSpec,
        mounting: Mounting,
        model: VehicleModel,
    ) -> Result<Self, MissionError> {
        let geom = ServoGeometry {
            intrinsics: prep.camera,
            mounting,
            mosaic_mpp: prep.mosaic_mpp,
        };
        let controller = Controller::new(
            geom,
            spec.controller,
            model,
            prep.reference_scale,
            prep.planner.clone(),
            spec.goals.clone(),
        )?;
        Ok(Self {
            controller,
            stop_when_done: spec.stop_when_done,
        })
    }

    /// Every goal has been docked.
    pub fn finished(&self) -> bool {
        self.controller.sequencer.finished()
    }

    /// One frame: localize it, update the controller with the estimate (none when the source
    /// is lost), command the thrusters. `dt` is the controller's time step, s.
    pub fn step(
        &mut self,
        index: usize,
        frame: &Frame,
        dt: f64,
        source: &mut dyn PoseSource,
        thrusters: &mut dyn Thrusters,
    ) -> Result<Step, MissionError> {
        let t = frame.t;
        let estimate = source.push(t, &frame.image).map_err(|e| match e {
            MissionError::Source { .. } => e,
            other => MissionError::Source {
                t,
                why: other.to_string(),
            },
        })?;
        let h_used = if estimate.ok {
            estimate.h_frame_to_mosaic
        } else {
            None
        };
        let control = self.controller.update(t, h_used.as_ref(), dt)?;
        thrusters.apply(&control.command)?;
        let leg = matches!(control.event, RouteEvent::Planned { .. })
            .then(|| self.controller.sequencer.leg().to_vec());
        Ok(Step {
            index,
            t,
            estimate,
            h_used,
            control,
            leg,
        })
    }

    /// The mission: starts `source` at `prior`, then steps on up to `frames` frames of
    /// `camera` (fewer when it runs out, when every goal is docked and the spec says to
    /// stop, or when `on_step` answers [`Flow::Stop`]), handing every step to `on_step`.
    pub fn fly(
        &mut self,
        frames: usize,
        prior: &Prior,
        camera: &mut dyn Camera,
        source: &mut dyn PoseSource,
        thrusters: &mut dyn Thrusters,
        on_step: &mut dyn FnMut(&Step) -> Result<Flow, MissionError>,
    ) -> Result<(), MissionError> {
        source.start(prior);
        let dt = camera.period_s();
        for index in 0..frames {
            let Some(frame) = camera.next_frame()? else {
                break;
            };
            let step = self.step(index, &frame, dt, source, thrusters)?;
            if on_step(&step)? == Flow::Stop {
                break;
            }
            if self.stop_when_done && self.finished() {
                break;
            }
        }
        Ok(())
    }
}
