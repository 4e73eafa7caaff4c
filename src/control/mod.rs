//! Visual control over the mosaic (paper section IV): drive the vehicle so that its image
//! centre reaches docking points on the mosaic, using only the frame-to-mosaic homographies
//! that localization gives.
//!
//! - [`jacobian`]: the image Jacobian of eq. (2) and the robot-to-camera Jacobian of eq. (4)
//!   from the camera's mounting on the vehicle.
//! - [`servo`]: the horizontal servo law, eqs. (1)–(6), with the pseudo-inverse restricted to
//!   surge and yaw and gain λ; auto-altitude from the homography's scale, eqs. (7)–(9).
//! - [`thrusters`]: the thruster layout and `B⁻¹` with direction-keeping saturation, and the
//!   vehicle model that turns wanted velocities into forces.
//! - [`route`]: waypoints planned by [`crate::plan`] from the current position to each goal,
//!   switching radius, docking.
//! - [`controller`]: all of the above, one update per pose estimate.
//!
//! Control knows nothing of how images are matched (it takes homographies) nor of the
//! simulator (`mission` closes the loop with it, on a vehicle or in `sim`).

// `!(x > tol)` is used on purpose: unlike `x <= tol` it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod controller;
pub mod jacobian;
pub mod route;
pub mod servo;
pub mod thrusters;

pub use controller::{ControlStep, Controller, ControllerConfig};
pub use jacobian::Mounting;
pub use route::{RouteConfig, RouteEvent, RoutePlanner, Sequencer, Target};
pub use servo::{ServoConfig, ServoGeometry, homography_scale};
pub use thrusters::{AxisModel, ThrusterCommand, ThrusterLayout, VehicleModel, VelocityTracker};

/// Errors of the control layer.
#[derive(Debug, thiserror::Error)]
pub enum ControlError {
    /// A controller or route setting out of its range.
    #[error("bad {name} = {value}: {why}")]
    BadParameter {
        /// The setting's name.
        name: String,
        /// Its value.
        value: f64,
        /// Why it is refused.
        why: String,
    },
    /// A point (start, goal, estimate) that is off the map's valid region.
    #[error("{what} at mosaic pixel ({x}, {y}) cannot be used: {why}")]
    OutsideMap {
        /// What the point is.
        what: String,
        /// Its x, mosaic pixels.
        x: f64,
        /// Its y, mosaic pixels.
        y: f64,
        /// Why it cannot be used.
        why: String,
    },
    /// No route joins the two points over the valid region.
    #[error("no path from mosaic pixel ({}, {}) to ({}, {}) over the valid region: {why}", from[0], from[1], to[0], to[1])]
    Unreachable {
        /// Start `[x, y]`, mosaic pixels.
        from: [f64; 2],
        /// Goal `[x, y]`, mosaic pixels.
        to: [f64; 2],
        /// Why, in words.
        why: String,
    },
    /// A homography (an estimate, the map's mosaic → floor) that cannot drive the vehicle.
    #[error("homography {what} cannot drive the vehicle: {why}")]
    BadHomography {
        /// Which homography.
        what: String,
        /// Why, in words.
        why: String,
    },
    /// Planning the route failed.
    #[error(transparent)]
    Plan(#[from] crate::plan::PlanError),
}
