//! A Phantom-500-class ROV: rigid-body dynamics with added mass, linear + quadratic drag,
//! hydrostatic restoring in roll/pitch, three thrusters (two horizontal aft ones giving a
//! surge force and a differential yaw moment, one vertical giving heave) with saturation and
//! first-order lag, an optional constant water current and wave-induced roll/pitch moments.
//! Integrated by fixed-step RK4 (default 200 Hz).
//!
//! Frames: world as in `world` (X, Y along the world image, Z down); body x forward,
//! y starboard, z down; attitude ZYX Euler (roll φ, pitch θ, yaw ψ), see `camera`.
//!
//! Equations (Fossen, "Handbook of Marine Craft Hydrodynamics", 2011, §6–8; Kirchhoff's
//! equations for a body with diagonal rigid-body + added inertia and the centre of gravity at
//! the body origin), on the velocity relative to the water ν_r = (v, ω) = ν − (Rᵀ v_c, 0):
//!
//! ```text
//! M_v v̇ = τ_v − ω × (M_v v) − D_v(v) v + g_v
//! M_ω ω̇ = τ_ω − ω × (M_ω ω) − v × (M_v v) − D_ω(ω) ω + g_ω + τ_waves
//! ṗ = R(Θ) v + v_c,   Θ̇ = T(Θ) ω,   Ṫ_i = (sat(u_i)·T_max,i − T_i) / τ_thr
//! ```
//!
//! `M = M_RB + M_A` diagonal, `D(ν) = D_l + D_q |ν|` diagonal. Using ν_r throughout is
//! Fossen's simplification for a constant, irrotational current (his eq. 10.6); with no
//! current ν_r = ν. The restoring terms come from weight W at the centre of gravity and
//! buoyancy B a distance BG above it.
//!
//! Parameter sources: the paper gives no numbers for its Phantom 500SP. The defaults are
//! assumptions for a ~1 m, 50 kg open-frame inspection ROV of that class, chosen to be
//! consistent with the class's advertised top surge speed of about 2–2.5 knots and with
//! typical identified values for small ROVs (added mass 30–110 % of mass per axis, quadratic
//! drag dominating above ~0.2 m/s); see [`VehicleParams::default`] for the resulting
//! steady-state speeds.

use nalgebra::{Rotation3, Vector3};
use serde::Serialize;

use super::SimError;
use super::camera::body_to_world;
pub use crate::control::ThrusterCommand;
use crate::control::{AxisModel, ThrusterLayout, VehicleModel};

/// Standard gravity, m/s².
pub const GRAVITY: f64 = 9.81;
/// Number of integrated states: position 3, Euler 3, ν_r 6, thrust 3.
const N_STATE: usize = 15;
/// Pitch beyond which the Euler-rate transform is singular; the state is clamped short of it.
const MAX_PITCH_RAD: f64 = 1.5;

/// Wave-induced roll and pitch moments: `K = A_roll sin(ωt)`, `M = A_pitch sin(ωt + 1.3)`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Waves {
    /// Amplitude of the roll moment `A_roll`, N·m.
    pub roll_moment_nm: f64,
    /// Amplitude of the pitch moment `A_pitch`, N·m.
    pub pitch_moment_nm: f64,
    /// Wave period `2π/ω`, seconds.
    pub period_s: f64,
}

/// The vehicle's parameters. Index order for 6-vectors: surge, sway, heave, roll, pitch, yaw.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct VehicleParams {
    /// Dry mass, kg.
    pub mass: f64,
    /// Rigid-body moments of inertia about body x, y, z, kg·m².
    pub inertia: [f64; 3],
    /// Added mass / inertia (−X_u̇, −Y_v̇, −Z_ẇ, −K_ṗ, −M_q̇, −N_ṙ), kg and kg·m², all ≥ 0.
    pub added_mass: [f64; 6],
    /// Linear drag (−X_u, …), N/(m/s) and N·m/(rad/s).
    pub linear_drag: [f64; 6],
    /// Quadratic drag (−X_u|u|, …), N/(m/s)² and N·m/(rad/s)².
    pub quadratic_drag: [f64; 6],
    /// Distance of the centre of buoyancy above the centre of gravity, m.
    pub bg: f64,
    /// Net buoyancy B − W, N (0: neutral; > 0 floats up).
    pub net_buoyancy: f64,
    /// Most forward thrust of each horizontal thruster, N (propellers are less efficient in
    /// reverse: see `horizontal_max_reverse`).
    pub horizontal_max_forward: f64,
    /// Most reverse thrust of each horizontal thruster, N.
    pub horizontal_max_reverse: f64,
    /// Half the lateral distance between the horizontal thrusters, m.
    pub thruster_arm: f64,
    /// Vertical thruster: most thrust either way, N (positive pushes down, +z).
    pub vertical_max: f64,
    /// First-order lag of every thruster, s.
    pub thruster_time_constant: f64,
    /// Water current in the world frame, m/s (constant).
    pub current: [f64; 3],
    /// Wave-induced roll and pitch moments; `None`: calm.
    pub waves: Option<Waves>,
    /// Integration step, s (RK4).
    pub dt: f64,
}

impl Default for VehicleParams {
    /// Assumed numbers for a Phantom-500-class ROV (see the module docs). Steady states:
    /// surge 1.21 m/s at full forward thrust (2 × 50 N = 10u + 60u²); yaw rate 1.00 rad/s
    /// (57°/s) spinning in place at the largest balanced differential, +35 N / −35 N
    /// (0.2 m × 70 N = 6r + 8r²); heave 0.373 m/s at full vertical thrust
    /// (40 N = 40w + 180w²).
    fn default() -> Self {
        Self {
            mass: 50.0,
            inertia: [2.0, 4.0, 4.5],
            added_mass: [15.0, 45.0, 55.0, 1.0, 2.0, 2.0],
            linear_drag: [10.0, 30.0, 40.0, 6.0, 8.0, 6.0],
            quadratic_drag: [60.0, 160.0, 180.0, 3.0, 4.0, 8.0],
            bg: 0.05,
            net_buoyancy: 0.0,
            horizontal_max_forward: 50.0,
            horizontal_max_reverse: 35.0,
            thruster_arm: 0.20,
            vertical_max: 40.0,
            thruster_time_constant: 0.15,
            current: [0.0; 3],
            waves: None,
            dt: 0.005,
        }
    }
}

impl VehicleParams {
    /// Checks every parameter is finite and in its range (`SimError::BadParameter` otherwise).
    pub fn validate(&self) -> Result<(), SimError> {
        let bad = |name: &str, value: f64, why: &str| {
            Err(SimError::BadParameter {
                name: name.into(),
                value,
                why: why.into(),
            })
        };
        let positive = [
            ("mass", self.mass),
            ("inertia x", self.inertia[0]),
            ("inertia y", self.inertia[1]),
            ("inertia z", self.inertia[2]),
            ("horizontal max forward thrust", self.horizontal_max_forward),
            ("horizontal max reverse thrust", self.horizontal_max_reverse),
            ("thruster arm", self.thruster_arm),
            ("vertical max thrust", self.vertical_max),
            ("thruster time constant", self.thruster_time_constant),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, v, "must be finite and > 0");
            }
        }
        for (i, v) in self
            .added_mass
            .iter()
            .chain(&self.linear_drag)
            .chain(&self.quadratic_drag)
            .enumerate()
        {
            if !(v.is_finite() && *v >= 0.0) {
                return bad(
                    &format!("added mass / drag coefficient #{i}"),
                    *v,
                    "must be ≥ 0",
                );
            }
        }
        if !(self.dt.is_finite() && self.dt > 0.0 && self.dt <= 0.01) {
            return bad("dt", self.dt, "RK4 step must be in (0, 0.01] s (≥ 100 Hz)");
        }
        for v in [self.bg, self.net_buoyancy].iter().chain(&self.current) {
            if !v.is_finite() {
                return bad("bg / net buoyancy / current", *v, "must be finite");
            }
        }
        Ok(())
    }

    /// Total (rigid + added) inertia per axis.
    pub fn total_mass(&self) -> [f64; 6] {
        let m = self.mass;
        let i = self.inertia;
        let a = self.added_mass;
        [
            m + a[0],
            m + a[1],
            m + a[2],
            i[0] + a[3],
            i[1] + a[4],
            i[2] + a[5],
        ]
    }

    /// The steady speed along axis `dof` under a constant force/moment: the positive root of
    /// `d_l s + d_q s² = |F|`, with F's sign.
    pub fn steady_speed(&self, dof: usize, force: f64) -> f64 {
        let (dl, dq) = (self.linear_drag[dof], self.quadratic_drag[dof]);
        let f = force.abs();
        let s = if dq > 0.0 {
            (-dl + (dl * dl + 4.0 * dq * f).sqrt()) / (2.0 * dq)
        } else if dl > 0.0 {
            f / dl
        } else {
            f64::INFINITY
        };
        s.copysign(force)
    }

    /// Steady surge speed at full forward thrust on both horizontal thrusters, m/s.
    pub fn max_surge_speed(&self) -> f64 {
        self.steady_speed(0, 2.0 * self.horizontal_max_forward)
    }

    /// The thruster geometry and limits, as the controller sees them.
    pub fn thrusters(&self) -> ThrusterLayout {
        ThrusterLayout {
            horizontal_max_forward: self.horizontal_max_forward,
            horizontal_max_reverse: self.horizontal_max_reverse,
            thruster_arm: self.thruster_arm,
            vertical_max: self.vertical_max,
        }
    }

    /// The actuated axes (surge, yaw, heave) as the controller models them: total inertia
    /// and drag of each (the model `B⁻¹` is computed from).
    pub fn control_model(&self) -> VehicleModel {
        let m = self.total_mass();
        let axis = |i: usize| AxisModel {
            inertia: m[i],
            linear_drag: self.linear_drag[i],
            quadratic_drag: self.quadratic_drag[i],
        };
        VehicleModel {
            surge: axis(0),
            yaw: axis(5),
            heave: axis(2),
            thrusters: self.thrusters(),
        }
    }

    /// Thruster commands (each in [−1, 1]) for a wanted surge force (N), yaw moment (N·m)
    /// and heave force (N, + down): `B⁻¹` then direction-keeping saturation, which lives
    /// with the controller ([`ThrusterLayout::allocate`]).
    pub fn allocate(&self, surge: f64, yaw: f64, heave: f64) -> ThrusterCommand {
        self.thrusters().allocate(surge, yaw, heave).command
    }

    fn thrust_target(&self, cmd: &ThrusterCommand) -> [f64; 3] {
        let h = |u: f64| {
            let u = if u.is_finite() {
                u.clamp(-1.0, 1.0)
            } else {
                0.0
            };
            if u >= 0.0 {
                u * self.horizontal_max_forward
            } else {
                u * self.horizontal_max_reverse
            }
        };
        let v = if cmd.vertical.is_finite() {
            cmd.vertical.clamp(-1.0, 1.0)
        } else {
            0.0
        };
        [h(cmd.port), h(cmd.starboard), v * self.vertical_max]
    }
}

/// The vehicle's pose and velocities.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct VehicleState {
    /// Centre of gravity in the world frame, m (z down: −z is the height above the floor).
    pub position: [f64; 3],
    /// Roll, pitch, yaw, rad.
    pub attitude: [f64; 3],
    /// Body velocity relative to the water (u, v, w, p, q, r).
    pub nu_r: [f64; 6],
    /// Actual thrust of port, starboard, vertical thrusters, N.
    pub thrust: [f64; 3],
}

impl VehicleState {
    /// At `position` (world, metres), level, heading `yaw` (radians), not moving, thrusters idle.
    pub fn at_rest(position: [f64; 3], yaw: f64) -> Self {
        Self {
            position,
            attitude: [0.0, 0.0, yaw],
            nu_r: [0.0; 6],
            thrust: [0.0; 3],
        }
    }

    /// Body axes → world axes, from roll, pitch and yaw.
    pub fn body_to_world(&self) -> Rotation3<f64> {
        body_to_world(self.attitude[0], self.attitude[1], self.attitude[2])
    }

    fn to_vec(self) -> [f64; N_STATE] {
        let mut x = [0.0; N_STATE];
        x[0..3].copy_from_slice(&self.position);
        x[3..6].copy_from_slice(&self.attitude);
        x[6..12].copy_from_slice(&self.nu_r);
        x[12..15].copy_from_slice(&self.thrust);
        x
    }

    fn from_vec(x: &[f64; N_STATE]) -> Self {
        let mut s = Self::at_rest([0.0; 3], 0.0);
        s.position.copy_from_slice(&x[0..3]);
        s.attitude.copy_from_slice(&x[3..6]);
        s.nu_r.copy_from_slice(&x[6..12]);
        s.thrust.copy_from_slice(&x[12..15]);
        s
    }
}

/// The simulated vehicle: parameters, state, time and the current thruster command.
#[derive(Clone, Debug)]
pub struct Vehicle {
    /// The vehicle's parameters.
    pub params: VehicleParams,
    state: VehicleState,
    t: f64,
    command: ThrusterCommand,
}

impl Vehicle {
    /// A vehicle in state `initial` at time 0 with no command; refuses invalid `params`.
    pub fn new(params: VehicleParams, initial: VehicleState) -> Result<Self, SimError> {
        params.validate()?;
        Ok(Self {
            params,
            state: initial,
            t: 0.0,
            command: ThrusterCommand::default(),
        })
    }

    /// The current state.
    pub fn state(&self) -> &VehicleState {
        &self.state
    }
    /// Simulated time, seconds since the start.
    pub fn time(&self) -> f64 {
        self.t
    }
    /// The thruster command in force.
    pub fn command(&self) -> ThrusterCommand {
        self.command
    }
    /// Replaces the thruster command (applied from the next step, through the thrusters' lag).
    pub fn set_command(&mut self, cmd: ThrusterCommand) {
        self.command = cmd;
    }

    /// Body velocity over ground (u, v, w, p, q, r): ν_r plus the current in body axes.
    pub fn velocity(&self) -> [f64; 6] {
        let c =
            self.state.body_to_world().inverse() * Vector3::from_column_slice(&self.params.current);
        let n = self.state.nu_r;
        [n[0] + c.x, n[1] + c.y, n[2] + c.z, n[3], n[4], n[5]]
    }

    /// Advances one RK4 step of `params.dt`.
    pub fn step(&mut self) {
        let dt = self.params.dt;
        let x = self.state.to_vec();
        let t = self.t;
        let k1 = self.deriv(t, &x);
        let k2 = self.deriv(t + dt / 2.0, &axpy(&x, dt / 2.0, &k1));
        let k3 = self.deriv(t + dt / 2.0, &axpy(&x, dt / 2.0, &k2));
        let k4 = self.deriv(t + dt, &axpy(&x, dt, &k3));
        let mut next = x;
        for i in 0..N_STATE {
            next[i] += dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
        }
        next[4] = next[4].clamp(-MAX_PITCH_RAD, MAX_PITCH_RAD);
        self.state = VehicleState::from_vec(&next);
        self.t += dt;
    }

    /// Steps until `duration` seconds have passed (rounded to whole steps).
    pub fn advance(&mut self, duration: f64) {
        let steps = (duration / self.params.dt).round().max(0.0) as usize;
        for _ in 0..steps {
            self.step();
        }
    }

    fn deriv(&self, t: f64, x: &[f64; N_STATE]) -> [f64; N_STATE] {
        let p = &self.params;
        let s = VehicleState::from_vec(x);
        let (phi, theta) = (s.attitude[0], s.attitude[1]);
        let r_bw = s.body_to_world();
        let m = p.total_mass();
        let v = Vector3::new(s.nu_r[0], s.nu_r[1], s.nu_r[2]);
        let w = Vector3::new(s.nu_r[3], s.nu_r[4], s.nu_r[5]);
        let mv = Vector3::new(m[0] * v.x, m[1] * v.y, m[2] * v.z);
        let mw = Vector3::new(m[3] * w.x, m[4] * w.y, m[5] * w.z);
        // Thrusters: port at y = −arm, starboard at y = +arm, both pushing along +x.
        let [tp, ts, tv] = s.thrust;
        let tau_v = Vector3::new(tp + ts, 0.0, tv);
        let mut tau_w = Vector3::new(0.0, 0.0, p.thruster_arm * (tp - ts));
        // Drag.
        let drag = |i: usize, x: f64| -(p.linear_drag[i] + p.quadratic_drag[i] * x.abs()) * x;
        let d_v = Vector3::new(drag(0, v.x), drag(1, v.y), drag(2, v.z));
        let d_w = Vector3::new(drag(3, w.x), drag(4, w.y), drag(5, w.z));
        // Restoring: down (world +Z) in body axes; weight at the CG, buoyancy BG above it.
        let down = r_bw.inverse() * Vector3::z();
        let weight = p.mass * GRAVITY;
        let buoyancy = weight + p.net_buoyancy;
        let g_v = (weight - buoyancy) * down;
        let r_b = Vector3::new(0.0, 0.0, -p.bg);
        let g_w = r_b.cross(&(-buoyancy * down));
        if let Some(waves) = p.waves {
            let ph = std::f64::consts::TAU * t / waves.period_s.max(1e-3);
            tau_w.x += waves.roll_moment_nm * ph.sin();
            tau_w.y += waves.pitch_moment_nm * (ph + 1.3).sin();
        }
        let f_v = tau_v + d_v + g_v - w.cross(&mv);
        let f_w = tau_w + d_w + g_w - w.cross(&mw) - v.cross(&mv);
        let mut dx = [0.0; N_STATE];
        let pdot = r_bw * v + Vector3::from_column_slice(&p.current);
        dx[0] = pdot.x;
        dx[1] = pdot.y;
        dx[2] = pdot.z;
        let (sp, cp) = phi.sin_cos();
        let (tt, ct) = (theta.tan(), theta.cos());
        dx[3] = w.x + sp * tt * w.y + cp * tt * w.z;
        dx[4] = cp * w.y - sp * w.z;
        dx[5] = (sp * w.y + cp * w.z) / ct;
        dx[6] = f_v.x / m[0];
        dx[7] = f_v.y / m[1];
        dx[8] = f_v.z / m[2];
        dx[9] = f_w.x / m[3];
        dx[10] = f_w.y / m[4];
        dx[11] = f_w.z / m[5];
        let target = p.thrust_target(&self.command);
        for i in 0..3 {
            dx[12 + i] = (target[i] - s.thrust[i]) / p.thruster_time_constant;
        }
        dx
    }
}

fn axpy(x: &[f64; N_STATE], a: f64, k: &[f64; N_STATE]) -> [f64; N_STATE] {
    let mut out = *x;
    for i in 0..N_STATE {
        out[i] += a * k[i];
    }
    out
}

/// Wraps an angle to (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    let r = a.rem_euclid(t);
    if r > std::f64::consts::PI { r - t } else { r }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn vehicle() -> Vehicle {
        Vehicle::new(
            VehicleParams::default(),
            VehicleState::at_rest([1.0, 2.0, -3.0], 0.4),
        )
        .unwrap()
    }

    #[test]
    fn no_drift_at_zero_thrust_without_current() {
        let mut v = vehicle();
        let start = *v.state();
        v.advance(60.0);
        let s = v.state();
        // Exactly zero forces at rest: any drift would be a bug, not rounding.
        for i in 0..3 {
            assert!((s.position[i] - start.position[i]).abs() < 1e-12, "{s:?}");
            assert!((s.attitude[i] - start.attitude[i]).abs() < 1e-12, "{s:?}");
        }
        // Coasting from 1 m/s: drag brings it to rest, no sideways drift, heading kept.
        let mut v = vehicle();
        let mut st = *v.state();
        st.nu_r[0] = 1.0;
        v = Vehicle::new(VehicleParams::default(), st).unwrap();
        v.advance(60.0);
        let s = v.state();
        assert!(s.nu_r[0].abs() < 1e-3, "still moving {s:?}");
        assert!((s.attitude[2] - 0.4).abs() < 1e-12 && s.nu_r[1].abs() < 1e-12);
    }

    #[test]
    fn reaches_the_documented_steady_state_speeds() {
        let p = VehicleParams::default();
        // The figures written in VehicleParams::default's docs.
        assert!((p.max_surge_speed() - 1.21).abs() < 0.005);
        // One axis at a time: combined surge and heave would pitch the vehicle through the
        // Munk moment (m_u − m_w)·u·w, which is physics, not the documented figure.
        let mut v = vehicle();
        v.set_command(ThrusterCommand {
            port: 1.0,
            starboard: 1.0,
            vertical: 0.0,
        });
        v.advance(40.0);
        let s = v.state();
        // 40 s is > 10 time constants of the response (m/(d_l + 2 d_q u) ≈ 0.4 s … 6.5 s).
        assert!((s.nu_r[0] - 1.2104).abs() < 1e-3, "surge {}", s.nu_r[0]);
        assert!(s.nu_r[1].abs() < 1e-12 && s.attitude[2] == 0.4, "{s:?}");
        let mut v = vehicle();
        v.set_command(ThrusterCommand {
            port: 0.0,
            starboard: 0.0,
            vertical: 1.0,
        });
        v.advance(40.0);
        let s = v.state();
        assert!((s.nu_r[2] - 0.3732).abs() < 1e-3, "heave {}", s.nu_r[2]);
        let mut v = vehicle();
        // Balanced differential: +35 N port, −35 N starboard, no net surge, so no coupling.
        v.set_command(ThrusterCommand {
            port: 35.0 / 50.0,
            starboard: -1.0,
            vertical: 0.0,
        });
        v.advance(30.0);
        let s = v.state();
        let expect = p.steady_speed(5, p.thruster_arm * 70.0);
        assert!((expect - 1.0).abs() < 1e-9, "documented yaw rate {expect}");
        assert!(
            (s.nu_r[5] - expect).abs() < 1e-4,
            "yaw rate {} vs {expect}",
            s.nu_r[5]
        );
        // Spinning in place does not translate the vehicle.
        assert!(s.nu_r[0].abs() < 1e-9 && s.nu_r[1].abs() < 1e-9, "{s:?}");
    }

    #[test]
    fn cannot_move_sideways_without_turning() {
        let mut v = vehicle();
        let mut cmd_rng = 12345u64;
        for _ in 0..200 {
            cmd_rng = cmd_rng
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let u = ((cmd_rng >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0;
            // Equal commands on both horizontal thrusters: no yaw moment.
            v.set_command(ThrusterCommand {
                port: u,
                starboard: u,
                vertical: -u,
            });
            v.advance(0.1);
        }
        let s = v.state();
        let (x0, y0, psi) = (1.0, 2.0, 0.4f64);
        let lateral = -(s.position[0] - x0) * psi.sin() + (s.position[1] - y0) * psi.cos();
        assert!(lateral.abs() < 1e-9, "moved sideways by {lateral} m: {s:?}");
        assert!((s.attitude[2] - psi).abs() < 1e-12);
    }

    #[test]
    fn a_current_carries_the_vehicle_and_thrusters_lag_and_saturate() {
        let p = VehicleParams {
            current: [0.2, -0.1, 0.0],
            ..VehicleParams::default()
        };
        let mut v = Vehicle::new(p, VehicleState::at_rest([0.0; 3], 0.0)).unwrap();
        v.advance(10.0);
        let s = v.state();
        assert!((s.position[0] - 2.0).abs() < 1e-9 && (s.position[1] + 1.0).abs() < 1e-9);
        let mut v = vehicle();
        v.set_command(ThrusterCommand {
            port: 5.0,
            starboard: 5.0,
            vertical: f64::NAN,
        });
        v.advance(v.params.thruster_time_constant);
        let t = v.state().thrust;
        // One time constant: 1 − e⁻¹ of the saturated 50 N.
        assert!(
            (t[0] - 50.0 * (1.0 - (-1.0f64).exp())).abs() < 0.05,
            "{t:?}"
        );
        assert_eq!(t[2], 0.0);
    }

    #[test]
    fn waves_rock_the_vehicle_and_it_rights_itself() {
        let p = VehicleParams {
            waves: Some(Waves {
                roll_moment_nm: 2.0,
                pitch_moment_nm: 2.0,
                period_s: 5.0,
            }),
            ..VehicleParams::default()
        };
        let mut v = Vehicle::new(p, VehicleState::at_rest([0.0; 3], 0.0)).unwrap();
        let mut max_roll = 0.0f64;
        for _ in 0..3000 {
            v.step();
            max_roll = max_roll.max(v.state().attitude[0].abs());
        }
        // Static heel from 2 N·m against W·BG = 24.5 N·m/rad is ~0.08 rad; dynamics add a bit.
        assert!(max_roll > 0.03 && max_roll < 0.3, "max roll {max_roll}");
    }
}
