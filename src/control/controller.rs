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
    /// The visual servo laws' gains and limits.
    pub servo: ServoConfig,
    /// How legs are planned and followed.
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
    /// The thruster commands to send.
    pub command: ThrusterCommand,
    /// The wanted surge (m/s), yaw rate (rad/s), heave (m/s, + down).
    pub want: [f64; 3],
    /// The point being servoed to, if any.
    pub target: Option<Target>,
    /// What the route did at this update.
    pub event: RouteEvent,
    /// The horizontal law's output, when it ran.
    pub horizontal: Option<HorizontalCommand>,
    /// `s − s_d` of the altitude law.
    pub scale_error: Option<f64>,
    /// The image centre on the mosaic by this estimate, px.
    pub centre_px: Option<[f64; 2]>,
    /// How the wanted wrench was turned into thruster commands.
    pub allocation: Allocation,
}

/// The controller (see the module docs).
#[derive(Clone, Debug)]
pub struct Controller {
    /// The camera and the map's metric scale.
    pub geometry: ServoGeometry,
    /// What the controller is tuned by.
    pub config: ControllerConfig,
    /// The map's reference scale `s_d` of frame → mosaic homographies.
    pub reference_scale: f64,
    /// Plans legs on the map's cost grid.
    pub planner: RoutePlanner,
    /// Walks the goals and their legs' waypoints.
    pub sequencer: Sequencer,
    tracker: VelocityTracker,
}

impl Controller {
    /// A controller servoing with `geometry` through `model`, flying `goals` (mosaic pixels) in
    /// order over `planner`'s grid; `reference_scale` is the map reference frame's mosaic pixels
    /// per frame pixel. Refuses invalid settings.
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::control::jacobian::Mounting;
    use crate::control::route::RoutePlanner;
    use crate::control::thrusters::{AxisModel, ThrusterLayout};
    use crate::geometry::camera::{CameraPose, Intrinsics, down_looking_base};
    use crate::raster::ImageView;

    fn controller(goals: Vec<[f64; 2]>) -> Controller {
        let intr = Intrinsics::with_size(160, 120).unwrap();
        let geometry = ServoGeometry {
            intrinsics: intr,
            mounting: Mounting {
                offset_m: [0.25, 0.0, 0.2],
                cam_to_body: down_looking_base(),
            },
            mosaic_mpp: 0.02,
        };
        let axis = |m, l, q| AxisModel {
            inertia: m,
            linear_drag: l,
            quadratic_drag: q,
        };
        let model = VehicleModel {
            surge: axis(65.0, 10.0, 60.0),
            yaw: axis(6.5, 6.0, 8.0),
            heave: axis(105.0, 40.0, 180.0),
            thrusters: ThrusterLayout {
                horizontal_max_forward: 50.0,
                horizontal_max_reverse: 35.0,
                thruster_arm: 0.2,
                vertical_max: 40.0,
            },
        };
        let cfg = ControllerConfig::default();
        let planner = RoutePlanner::new(
            ImageView::new(200, 200, &vec![255u8; 200 * 200]),
            &cfg.route,
        )
        .unwrap();
        let h = CameraPose::looking_down(2.0, 2.0, 2.0, 0.0)
            .h_frame_to_world(&intr, 0.02)
            .unwrap();
        let s = crate::control::servo::homography_scale(&h);
        Controller::new(geometry, cfg, model, s, planner, goals).unwrap()
    }

    fn h_at(x: f64, y: f64) -> Homography {
        CameraPose::looking_down(x, y, 2.0, 0.0)
            .h_frame_to_world(&Intrinsics::with_size(160, 120).unwrap(), 0.02)
            .unwrap()
    }

    #[test]
    fn a_goal_ahead_drives_forward_and_a_lost_estimate_brakes() {
        // Camera over floor (2, 2) m = mosaic (100, 100); goal 1 m ahead (+X).
        let mut c = controller(vec![[150.0, 100.0]]);
        let step = c.update(0.0, Some(&h_at(2.0, 2.0)), 0.1).unwrap();
        assert!(matches!(step.event, RouteEvent::Planned { goal: 0, .. }));
        assert!(step.want[0] > 0.0 && step.command.port > 0.0 && step.command.starboard > 0.0);
        // Level at the reference altitude: no heave wanted.
        assert!(step.want[2].abs() < 1e-9, "{:?}", step.want);
        // Lost: nothing wanted, and the model (moving forward now) is braked.
        let lost = c.update(0.1, None, 0.1).unwrap();
        assert_eq!(lost.want, [0.0; 3]);
        assert!(
            lost.command.port < 0.0 && lost.command.starboard < 0.0,
            "{:?}",
            lost.command
        );
        assert!(lost.target.is_none());
    }

    #[test]
    fn goals_outside_the_valid_region_are_refused_at_construction() {
        let c = controller(vec![[10.0, 10.0]]);
        let r = Controller::new(
            c.geometry,
            c.config,
            c.tracker.model,
            c.reference_scale,
            c.planner.clone(),
            vec![[10.0, 10.0], [900.0, 3.0]],
        );
        let e = r.unwrap_err().to_string();
        assert!(
            e.contains("goal 2") && e.contains("off the 200×200 mosaic"),
            "{e}"
        );
    }
}
