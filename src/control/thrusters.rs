//! From wanted velocities to thruster commands: the `B⁻¹` block of the paper's Fig. 5.
//!
//! The vehicle has two horizontal aft thrusters (port at `y = −arm`, starboard at `y = +arm`,
//! both pushing along body +x) and one vertical one (positive pushes down, +z). The thruster
//! matrix maps thrusts to the body wrench:
//!
//! ```text
//! [X]   [ 1     1   0 ] [T_port     ]        T_port      = X/2 + N/(2·arm)
//! [N] = [ arm −arm  0 ] [T_starboard]   ⇒    T_starboard = X/2 − N/(2·arm)
//! [Z]   [ 0     0   1 ] [T_vertical ]        T_vertical  = Z
//! ```
//!
//! [`ThrusterLayout::allocate`] is that inverse followed by saturation that keeps the
//! horizontal command's direction: when a horizontal thruster would exceed its limit (forward
//! and reverse limits differ), both are scaled by the same factor, so the ratio of surge
//! force to yaw moment, and hence the direction the servo law asked for, is kept. The
//! vertical thruster belongs to the decoupled altitude controller and saturates on its own.
//!
//! The forces come from [`VelocityTracker`]: the steady-state force that holds a speed
//! against the drag (`d_l·v + d_q·v·|v|`, what the paper's `B⁻¹` computes "for the required
//! (steady state) velocities"), plus a term that brings a model of the axis to the wanted
//! speed with time constant `τ`. The model is integrated with the forces actually applied
//! (after saturation), so it is the vehicle's own prediction of its velocity through the water,
//! needing no velocity sensor (the paper's vehicle had none: vision is the only sensor).

use serde::Serialize;

/// Normalized thruster commands in [−1, 1] (values outside saturate; NaN counts as 0).
/// Positive port/starboard push forward; positive vertical pushes down (+z).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ThrusterCommand {
    /// Port horizontal thruster, [−1, 1] (+ forward).
    pub port: f64,
    /// Starboard horizontal thruster, [−1, 1] (+ forward).
    pub starboard: f64,
    /// Vertical thruster, [−1, 1] (+ down).
    pub vertical: f64,
}

/// Where the thrusters are and how hard they push.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ThrusterLayout {
    /// Horizontal thrusters: most forward and most reverse thrust, N.
    pub horizontal_max_forward: f64,
    /// Most reverse thrust of a horizontal thruster, N.
    pub horizontal_max_reverse: f64,
    /// Half the lateral distance between the horizontal thrusters, m.
    pub thruster_arm: f64,
    /// Vertical thruster: most thrust either way, N.
    pub vertical_max: f64,
}

/// What [`ThrusterLayout::allocate`] did.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Allocation {
    /// The normalized thruster commands.
    pub command: ThrusterCommand,
    /// Factor the horizontal thrusts were scaled by (1: no saturation).
    pub horizontal_scale: f64,
    /// The wrench actually requested of the thrusters after saturation: surge force (N),
    /// yaw moment (N·m), heave force (N).
    pub applied: [f64; 3],
}

impl ThrusterLayout {
    /// `B⁻¹` then saturation (see the module docs). Non-finite inputs count as 0.
    pub fn allocate(&self, surge_n: f64, yaw_nm: f64, heave_n: f64) -> Allocation {
        let f = |v: f64| if v.is_finite() { v } else { 0.0 };
        let (x, n, z) = (f(surge_n), f(yaw_nm), f(heave_n));
        let port = x / 2.0 + n / (2.0 * self.thruster_arm);
        let starboard = x / 2.0 - n / (2.0 * self.thruster_arm);
        let limit = |t: f64| {
            if t >= 0.0 {
                self.horizontal_max_forward
            } else {
                self.horizontal_max_reverse
            }
        };
        let worst = (port.abs() / limit(port)).max(starboard.abs() / limit(starboard));
        let scale = if worst > 1.0 { 1.0 / worst } else { 1.0 };
        let (port, starboard) = (port * scale, starboard * scale);
        let vertical = z.clamp(-self.vertical_max, self.vertical_max);
        Allocation {
            command: ThrusterCommand {
                port: port / limit(port),
                starboard: starboard / limit(starboard),
                vertical: vertical / self.vertical_max,
            },
            horizontal_scale: scale,
            applied: [
                port + starboard,
                self.thruster_arm * (port - starboard),
                vertical,
            ],
        }
    }
}

/// One degree of freedom's dynamics: `m·v̇ = F − d_l·v − d_q·v·|v|` (inertia including added
/// mass; drag linear and quadratic).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct AxisModel {
    /// Inertia including added mass: kg (surge, heave) or kg·m² (yaw).
    pub inertia: f64,
    /// Linear drag `d_l`: N per m/s (surge, heave) or N·m per rad/s (yaw).
    pub linear_drag: f64,
    /// Quadratic drag `d_q`: N per (m/s)² (surge, heave) or N·m per (rad/s)² (yaw).
    pub quadratic_drag: f64,
}

impl AxisModel {
    /// The force that holds speed `v` against the drag.
    pub fn steady_force(&self, v: f64) -> f64 {
        self.linear_drag * v + self.quadratic_drag * v * v.abs()
    }
    fn accel(&self, v: f64, force: f64) -> f64 {
        (force - self.steady_force(v)) / self.inertia
    }
}

/// The vehicle as the controller models it: the three actuated axes and the thrusters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct VehicleModel {
    /// Forward motion.
    pub surge: AxisModel,
    /// Turning about the vertical.
    pub yaw: AxisModel,
    /// Vertical motion (+ down).
    pub heave: AxisModel,
    /// The thrusters' limits and placement.
    pub thrusters: ThrusterLayout,
}

/// Wanted velocities → thruster commands through the vehicle model (see the module docs).
#[derive(Clone, Debug)]
pub struct VelocityTracker {
    /// The vehicle model the commands are computed through.
    pub model: VehicleModel,
    /// Time constant the model's velocity is brought to the wanted one with, s.
    pub tau_s: f64,
    /// Predicted velocity through the water: surge (m/s), yaw rate (rad/s), heave (m/s).
    predicted: [f64; 3],
}

impl VelocityTracker {
    /// A tracker through `model` with time constant `tau_s` seconds, predicting rest.
    pub fn new(model: VehicleModel, tau_s: f64) -> Self {
        Self {
            model,
            tau_s,
            predicted: [0.0; 3],
        }
    }

    /// Predicted velocity through the water: surge (m/s), yaw rate (rad/s), heave (m/s).
    pub fn predicted(&self) -> [f64; 3] {
        self.predicted
    }

    /// Forgets the prediction (the vehicle is known to be at rest).
    pub fn reset(&mut self) {
        self.predicted = [0.0; 3];
    }

    /// The command for wanted velocities `want` = (surge m/s, yaw rate rad/s, heave m/s, + down),
    /// held for the next `dt` seconds; advances the model by `dt` with the applied forces.
    pub fn command(&mut self, want: [f64; 3], dt: f64) -> Allocation {
        let axes = [self.model.surge, self.model.yaw, self.model.heave];
        let mut force = [0.0; 3];
        for i in 0..3 {
            let a = axes[i];
            let w = if want[i].is_finite() { want[i] } else { 0.0 };
            force[i] = a.steady_force(w) + a.inertia * (w - self.predicted[i]) / self.tau_s;
        }
        let alloc = self.model.thrusters.allocate(force[0], force[1], force[2]);
        // Integrate the model over dt with the applied forces: Euler sub-steps of 10 ms, well
        // under the fastest axis's time constant (yaw, m/(d_l + 2 d_q r) ≈ 0.4 s at 1 rad/s).
        if dt.is_finite() && dt > 0.0 {
            let n = (dt / 0.01).ceil().clamp(1.0, 1000.0) as usize;
            let h = dt / n as f64;
            for _ in 0..n {
                for ((v, a), f) in self.predicted.iter_mut().zip(&axes).zip(&alloc.applied) {
                    *v += h * a.accel(*v, *f);
                }
            }
        }
        alloc
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> ThrusterLayout {
        ThrusterLayout {
            horizontal_max_forward: 50.0,
            horizontal_max_reverse: 35.0,
            thruster_arm: 0.2,
            vertical_max: 40.0,
        }
    }

    #[test]
    fn allocation_inverts_the_thruster_matrix_when_within_limits() {
        let a = layout().allocate(30.0, 2.0, -10.0);
        assert_eq!(a.horizontal_scale, 1.0);
        // port = 15 + 5 = 20 N, starboard = 15 − 5 = 10 N.
        assert!((a.command.port - 0.4).abs() < 1e-12 && (a.command.starboard - 0.2).abs() < 1e-12);
        assert!((a.command.vertical + 0.25).abs() < 1e-12);
        assert!((a.applied[0] - 30.0).abs() < 1e-12 && (a.applied[1] - 2.0).abs() < 1e-12);
    }

    #[test]
    fn saturation_keeps_the_direction_of_the_horizontal_command() {
        // Far beyond the limits, forward, reverse, turning either way.
        for &(x, n) in &[
            (500.0, 30.0),
            (-400.0, 10.0),
            (80.0, -40.0),
            (0.0, 100.0),
            (-90.0, -25.0),
        ] {
            let a = layout().allocate(x, n, 0.0);
            assert!(a.horizontal_scale < 1.0, "({x}, {n}) should saturate");
            // Each thruster within its limit (1e-12: rounding of the scaled value).
            assert!(
                a.command.port.abs() <= 1.0 + 1e-12 && a.command.starboard.abs() <= 1.0 + 1e-12
            );
            // One of them at its limit: the whole authority is used.
            assert!((a.command.port.abs().max(a.command.starboard.abs()) - 1.0).abs() < 1e-12);
            // The applied wrench is parallel to the wanted one (cross product ~0, same sense).
            let cross = a.applied[0] * n - a.applied[1] * x;
            let dot = a.applied[0] * x + a.applied[1] * n;
            assert!(
                cross.abs() < 1e-9 * (x.abs() + n.abs()).powi(2),
                "({x},{n}) → {:?}",
                a.applied
            );
            assert!(dot > 0.0);
        }
        // Vertical saturates alone and NaN counts as zero.
        let a = layout().allocate(f64::NAN, 0.0, 100.0);
        assert_eq!(a.command.vertical, 1.0);
        assert_eq!((a.command.port, a.command.starboard), (0.0, 0.0));
    }

    #[test]
    fn the_tracker_brings_its_model_to_the_wanted_speed_with_its_time_constant() {
        let axis = AxisModel {
            inertia: 65.0,
            linear_drag: 10.0,
            quadratic_drag: 60.0,
        };
        let model = VehicleModel {
            surge: axis,
            yaw: AxisModel {
                inertia: 6.5,
                linear_drag: 6.0,
                quadratic_drag: 8.0,
            },
            heave: AxisModel {
                inertia: 105.0,
                linear_drag: 40.0,
                quadratic_drag: 180.0,
            },
            thrusters: layout(),
        };
        let mut t = VelocityTracker::new(model, 0.5);
        let mut last = t.command([0.3, 0.0, 0.0], 0.1);
        for _ in 0..29 {
            last = t.command([0.3, 0.0, 0.0], 0.1);
        }
        // After 3 s = 6τ the model is within e⁻⁶ ≈ 0.25 % of 0.3 m/s (plus Euler's error).
        assert!(
            (t.predicted()[0] - 0.3).abs() < 0.003,
            "{:?}",
            t.predicted()
        );
        // And the force is the steady-state one, 10·0.3 + 60·0.09 = 8.4 N.
        assert!((last.applied[0] - 8.4).abs() < 0.1, "{:?}", last.applied);
    }
}
