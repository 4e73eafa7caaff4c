//! The whole controller of the paper's Fig. 5, one update per pose estimate: route
//! ([`super::route`]) → horizontal servo law and auto-altitude ([`super::servo`]) → wanted
//! velocities → vehicle model and `B⁻¹` ([`super::thrusters`]) → thruster commands.
//!
//! Without a pose (the localizer is lost), the wanted velocities are zero: the vehicle
//! brakes and waits where it is rather than drive on a stale estimate.

use serde::Serialize;

use super::ControlError;
use super::route::{RouteConfig, RouteEvent, RoutePlanner, Sequencer, Target};
use super::servo::{
    HorizontalCommand, ServoConfig, ServoGeometry, altitude, centre_on_mosaic, horizontal,
};
use super::thrusters::{Allocation, ThrusterCommand, VehicleModel, VelocityTracker};
use crate::geometry::Homography;

/// Everything the controller is tuned by.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControllerConfig {
    pub servo: ServoConfig,
    pub route: RouteConfig,
    /// Time constant of the velocity tracking through the vehicle model, s (0.5 s with
    /// λ = 0.6/s damps the outer loop `τs² + s + λ` to ζ = 1/(2√(λτ)) ≈ 0.9).
    pub tracker_tau_s: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            servo: ServoConfig::default(),
            route: RouteConfig::default(),
            tracker_tau_s: 0.5,
        }
    }
}

/// One update's result.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ControlStep {
    pub command: ThrusterCommand,
    /// The wanted surge (m/s), yaw rate (rad/s), heave (m/s, + down).
    pub want: [f64; 3],
    pub target: Option<Target>,
    pub event: RouteEvent,
    pub horizontal: Option<HorizontalCommand>,
    /// `s − s_d` of the altitude law.
    pub scale_error: Option<f64>,
    /// The image centre on the mosaic by this estimate, px.
    pub centre_px: Option<[f64; 2]>,
    pub allocation: Allocation,
}

/// The controller (see the module docs).
#[derive(Clone, Debug)]
pub struct Controller {
    pub geometry: ServoGeometry,
    pub config: ControllerConfig,
    /// The map's reference scale `s_d` of frame → mosaic homographies.
    pub reference_scale: f64,
    pub planner: RoutePlanner,
    pub sequencer: Sequencer,
    tracker: VelocityTracker,
}

impl Controller {
    pub fn new(
        geometry: ServoGeometry,
        config: ControllerConfig,
        model: VehicleModel,
        reference_scale: f64,
        planner: RoutePlanner,
        goals: Vec<[f64; 2]>,
    ) -> Result<Self, ControlError> {
        config.servo.validate()?;
        config.route.validate()?;
        if !(config.tracker_tau_s.is_finite() && config.tracker_tau_s > 0.0) {
            return Err(ControlError::BadParameter {
                name: "tracker time constant (s)".into(),
                value: config.tracker_tau_s,
                why: "must be finite and > 0".into(),
            });
        }
        if !(reference_scale.is_finite() && reference_scale > 0.0) {
            return Err(ControlError::BadParameter {
                name: "reference scale".into(),
                value: reference_scale,
                why: "must be finite and > 0".into(),
            });
        }
        if !(geometry.mosaic_mpp.is_finite() && geometry.mosaic_mpp > 0.0) {
            return Err(ControlError::BadParameter {
                name: "mosaic metres per pixel".into(),
                value: geometry.mosaic_mpp,
                why: "the controller needs a metric map".into(),
            });
        }
        for (i, g) in goals.iter().enumerate() {
            planner.check(&format!("goal {}", i + 1), *g)?;
        }
        Ok(Self {
            geometry,
            config,
            reference_scale,
            planner,
            sequencer: Sequencer::new(goals),
            tracker: VelocityTracker::new(model, config.tracker_tau_s),
        })
    }

    /// One update at time `t` with the latest estimate (`None`: lost); the command is held
    /// for `dt` seconds, until the next update.
    pub fn update(
        &mut self,
        t: f64,
        h_frame_to_mosaic: Option<&Homography>,
        dt: f64,
    ) -> Result<ControlStep, ControlError> {
        let mut step = ControlStep {
            command: ThrusterCommand::default(),
            want: [0.0; 3],
            target: None,
            event: RouteEvent::None,
            horizontal: None,
            scale_error: None,
            centre_px: None,
            allocation: self.tracker.model.thrusters.allocate(0.0, 0.0, 0.0),
        };
        if let Some(h) = h_frame_to_mosaic
            && let Some(centre) = centre_on_mosaic(&self.geometry.intrinsics, h)
        {
            step.centre_px = Some(centre);
            let (target, event) = self.sequencer.update(
                t,
                centre,
                self.geometry.mosaic_mpp,
                &self.config.route,
                &self.planner,
            )?;
            step.target = target;
            step.event = event;
            if let Some(target) = target {
                let hc = horizontal(&self.geometry, &self.config.servo, h, target.point_px)?;
                step.want[0] = hc.surge;
                step.want[1] = hc.yaw_rate;
                step.horizontal = Some(hc);
            }
            let (w, e) = altitude(&self.geometry, &self.config.servo, h, self.reference_scale)?;
            step.want[2] = w;
            step.scale_error = Some(e);
        }
        step.allocation = self.tracker.command(step.want, dt);
        step.command = step.allocation.command;
        Ok(step)
    }
}
