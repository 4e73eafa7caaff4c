//! Waypoints to each goal: planned over the mosaic's cost map by [`crate::plan`] from the
//! current position, then followed in order with a switching radius, and the goal itself
//! approached until docked: held for a settling time, never farther than the holding radius,
//! with the mean position over that time within the docking radius. The mean is what makes
//! docking possible under waves: their roll and pitch swing the image centre over the floor
//! by the altitude times the angle (±4 cm per half degree at the paper's 4.29 m), around the
//! vehicle's own position, and the law cannot hold the swinging point still. A new goal
//! (the next of the list, or one set by [`Sequencer::set_goals`]) is planned from wherever
//! the vehicle is then, as the paper's operator clicks did.
//!
//! Positions are mosaic pixels; radii are metres (converted with the map's scale).

use serde::Serialize;

use super::ControlError;
use crate::plan::PlanError;
use crate::plan::cost::{CostConfig, CostMap, build_cost_map};
use crate::plan::planner::{Plan, plan_on_map};
use crate::plan::waypoints::WaypointConfig;
use crate::raster::ImageView;

/// Radii and planning parameters.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RouteConfig {
    /// An intermediate waypoint counts as passed within this distance, m.
    pub switch_radius_m: f64,
    /// The goal counts as docked when the mean position over the settling time is within
    /// this distance…, m
    pub dock_radius_m: f64,
    /// …and no position during it farther than this, m…
    pub hold_radius_m: f64,
    /// …held for this long, s.
    pub settle_s: f64,
    /// How the cost grid is made from the map's valid region.
    pub cost: CostConfig,
    /// How waypoints are picked along a planned path.
    pub waypoints: WaypointConfig,
}

impl Default for RouteConfig {
    /// 0.4 m switching (about one vehicle length: passes turning points without stopping);
    /// docking with the mean position over 2 s within 0.05 m (half the 0.1 m the issue asks
    /// of a reached goal, so the estimate's own error has room) and every position within
    /// 0.15 m (a wave swing, not a pass by).
    fn default() -> Self {
        Self {
            switch_radius_m: 0.4,
            dock_radius_m: 0.05,
            hold_radius_m: 0.15,
            settle_s: 2.0,
            cost: CostConfig::default(),
            waypoints: WaypointConfig::default(),
        }
    }
}

impl RouteConfig {
    /// Checks every setting is finite and in its range (`ControlError::BadParameter` otherwise).
    pub fn validate(&self) -> Result<(), ControlError> {
        for (name, v) in [
            ("switch radius (m)", self.switch_radius_m),
            ("dock radius (m)", self.dock_radius_m),
            ("hold radius (m)", self.hold_radius_m),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(ControlError::BadParameter {
                    name: name.into(),
                    value: v,
                    why: "must be finite and > 0".into(),
                });
            }
        }
        if !(self.settle_s.is_finite() && self.settle_s >= 0.0) {
            return Err(ControlError::BadParameter {
                name: "settle time (s)".into(),
                value: self.settle_s,
                why: "must be finite and ≥ 0".into(),
            });
        }
        self.cost.validate()?;
        Ok(())
    }
}

/// The planner over one mosaic's valid region.
#[derive(Clone, Debug)]
pub struct RoutePlanner {
    /// The cost grid over the map's valid region.
    pub cost: CostMap,
    /// How waypoints are picked along a planned path.
    pub waypoints: WaypointConfig,
}

impl RoutePlanner {
    /// Builds the cost map from the map's valid mask (non-zero = covered), mosaic pixels.
    pub fn new(mask: ImageView<'_, u8>, cfg: &RouteConfig) -> Result<Self, ControlError> {
        Ok(Self {
            cost: build_cost_map(mask, None, &cfg.cost)?,
            waypoints: cfg.waypoints,
        })
    }

    /// Checks that `p` (mosaic pixels) lies on a plannable cell.
    pub fn check(&self, what: &str, p: [f64; 2]) -> Result<(), ControlError> {
        let outside = |why: String| ControlError::OutsideMap {
            what: what.into(),
            x: p[0],
            y: p[1],
            why,
        };
        let cell = self.cost.full_to_cell(p[0], p[1]).map_err(|_| {
            outside(format!(
                "it is off the {}×{} mosaic",
                self.cost.full_width, self.cost.full_height
            ))
        })?;
        let valid = self.cost.valid.at(cell).copied().unwrap_or(0);
        if valid == 0 {
            return Err(outside(format!(
                "it is outside the mosaic's valid region (planning cell {cell} at {} px per cell is not fully covered)",
                self.cost.scale
            )));
        }
        Ok(())
    }

    /// Waypoints from `from` to `to` (mosaic pixels), not including the start; the last one
    /// is `to` exactly (the planner works on cell centres; docking is at the clicked point).
    pub fn plan(&self, from: [f64; 2], to: [f64; 2]) -> Result<Vec<[f64; 2]>, ControlError> {
        self.plan_leg(from, to).map(|(_, w)| w)
    }

    /// [`RoutePlanner::plan`] with the planner's whole answer beside the waypoints: the path
    /// (cell centres, mosaic pixels) and its accumulated cost, what `mosaicnav plan` prints
    /// for the same points.
    pub fn plan_leg(
        &self,
        from: [f64; 2],
        to: [f64; 2],
    ) -> Result<(Plan, Vec<[f64; 2]>), ControlError> {
        let p = plan_on_map(
            &self.cost,
            (from[0], from[1]),
            (to[0], to[1]),
            &self.waypoints,
        )
        .map_err(|e| match e {
            PlanError::Unreachable { .. } => ControlError::Unreachable {
                from,
                to,
                why: e.to_string(),
            },
            other => ControlError::Plan(other),
        })?;
        let mut w: Vec<[f64; 2]> = p.waypoints.iter().copied().skip(1).collect();
        match w.last_mut() {
            Some(last) => *last = to,
            None => w.push(to),
        }
        Ok((p, w))
    }
}

/// What happened at a sequencer update.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum RouteEvent {
    /// Nothing happened this step.
    None,
    /// A leg to goal `goal` was planned from the current position.
    Planned {
        /// Index of the goal.
        goal: usize,
        /// Waypoints of the planned leg.
        waypoints: usize,
    },
    /// Waypoint `waypoint` of goal `goal`'s leg was passed.
    Switched {
        /// Index of the goal.
        goal: usize,
        /// Index of the waypoint within the goal's leg.
        waypoint: usize,
    },
    /// Goal `goal` was docked.
    Docked {
        /// Index of the goal.
        goal: usize,
    },
}

/// Where to go now.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Target {
    /// The point to servo to, mosaic px.
    pub point_px: [f64; 2],
    /// Index of the goal it leads to.
    pub goal: usize,
    /// Index of the waypoint within the goal's leg.
    pub waypoint: usize,
    /// The target is the goal itself (docking) rather than an intermediate waypoint.
    pub docking: bool,
}

/// Follows the goals' legs in order (see the module docs).
#[derive(Clone, Debug)]
pub struct Sequencer {
    goals: Vec<[f64; 2]>,
    goal: usize,
    leg: Vec<[f64; 2]>,
    next: usize,
    /// Positions (time, mosaic px) since the vehicle came within the holding radius of the
    /// goal, the last `settle_s` of them.
    holding: std::collections::VecDeque<(f64, [f64; 2])>,
    holding_since: Option<f64>,
    docked: Vec<usize>,
}

impl Sequencer {
    /// A sequencer at the first of `goals` (mosaic pixels), no leg planned yet.
    pub fn new(goals: Vec<[f64; 2]>) -> Self {
        Self {
            goals,
            goal: 0,
            leg: Vec::new(),
            next: 0,
            holding: std::collections::VecDeque::new(),
            holding_since: None,
            docked: Vec::new(),
        }
    }

    /// Replaces the remaining goals; the first is planned from the current position at the
    /// next update.
    pub fn set_goals(&mut self, goals: Vec<[f64; 2]>) {
        self.goals.truncate(self.goal.min(self.goals.len()));
        let first = self.goals.len();
        self.goals.extend(goals);
        self.goal = first;
        self.leg.clear();
        self.next = 0;
        self.stop_holding();
    }

    fn stop_holding(&mut self) {
        self.holding.clear();
        self.holding_since = None;
    }

    /// The goals, mosaic pixels, in flying order.
    pub fn goals(&self) -> &[[f64; 2]] {
        &self.goals
    }
    /// Indices of the goals docked so far, in order.
    pub fn docked(&self) -> &[usize] {
        &self.docked
    }
    /// The current leg's waypoints (empty before its planning).
    pub fn leg(&self) -> &[[f64; 2]] {
        &self.leg
    }
    /// All goals docked: the vehicle holds the last one.
    pub fn finished(&self) -> bool {
        self.goal >= self.goals.len()
    }

    /// Advances with the current position `pos` (mosaic px) at time `t`; `mpp` converts the
    /// radii. Returns where to go (None: no goal at all) and what happened.
    pub fn update(
        &mut self,
        t: f64,
        pos: [f64; 2],
        mpp: f64,
        cfg: &RouteConfig,
        planner: &RoutePlanner,
    ) -> Result<(Option<Target>, RouteEvent), ControlError> {
        let dist = |a: [f64; 2], b: [f64; 2]| (a[0] - b[0]).hypot(a[1] - b[1]) * mpp;
        if self.finished() {
            // Station keeping on the last goal.
            return Ok((
                self.goals.last().map(|&g| Target {
                    point_px: g,
                    goal: self.goals.len() - 1,
                    waypoint: self.leg.len().saturating_sub(1),
                    docking: true,
                }),
                RouteEvent::None,
            ));
        }
        let mut event = RouteEvent::None;
        if self.leg.is_empty() {
            self.leg = planner.plan(pos, self.goals[self.goal])?;
            self.next = 0;
            event = RouteEvent::Planned {
                goal: self.goal,
                waypoints: self.leg.len(),
            };
        }
        let last = self.leg.len() - 1;
        // Pass every intermediate waypoint already within the switching radius.
        while self.next < last && dist(pos, self.leg[self.next]) < cfg.switch_radius_m {
            event = RouteEvent::Switched {
                goal: self.goal,
                waypoint: self.next,
            };
            self.next += 1;
        }
        if self.next == last {
            if dist(pos, self.leg[last]) <= cfg.hold_radius_m {
                let since = *self.holding_since.get_or_insert(t);
                self.holding.push_back((t, pos));
                while self
                    .holding
                    .front()
                    .is_some_and(|&(t0, _)| t - t0 > cfg.settle_s)
                {
                    self.holding.pop_front();
                }
                let n = self.holding.len() as f64;
                let mean = self
                    .holding
                    .iter()
                    .fold([0.0, 0.0], |m, &(_, p)| [m[0] + p[0] / n, m[1] + p[1] / n]);
                if t - since >= cfg.settle_s && dist(mean, self.leg[last]) < cfg.dock_radius_m {
                    let g = self.goal;
                    self.docked.push(g);
                    self.goal += 1;
                    self.stop_holding();
                    let target = Target {
                        point_px: self.leg[last],
                        goal: g,
                        waypoint: last,
                        docking: true,
                    };
                    if !self.finished() {
                        self.leg.clear();
                    }
                    return Ok((Some(target), RouteEvent::Docked { goal: g }));
                }
            } else {
                self.stop_holding();
            }
        }
        Ok((
            Some(Target {
                point_px: self.leg[self.next],
                goal: self.goal,
                waypoint: self.next,
                docking: self.next == last,
            }),
            event,
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planner() -> (RoutePlanner, RouteConfig) {
        // 80×60 px valid except a wall at x = 36..44 for y < 40.
        let (w, h) = (80, 60);
        let mut mask = vec![255u8; w * h];
        for y in 0..40 {
            for x in 36..44 {
                mask[y * w + x] = 0;
            }
        }
        let cfg = RouteConfig {
            cost: CostConfig {
                scale: 2,
                ..CostConfig::default()
            },
            // 4 px at the tests' 0.01 m/px; docking stays 0.05 m = 5 px.
            switch_radius_m: 0.04,
            ..RouteConfig::default()
        };
        (
            RoutePlanner::new(ImageView::new(w, h, &mask), &cfg).unwrap(),
            cfg,
        )
    }

    #[test]
    fn sequencer_switches_docks_after_settling_and_plans_the_next_goal_from_where_it_is() {
        let (p, cfg) = planner();
        let mpp = 0.01;
        let goals = vec![[70.0, 10.0], [10.0, 10.0]];
        let mut s = Sequencer::new(goals.clone());
        let (t0, e0) = s.update(0.0, [10.0, 10.0], mpp, &cfg, &p).unwrap();
        assert!(matches!(e0, RouteEvent::Planned { goal: 0, .. }));
        let leg = s.leg().to_vec();
        assert!(leg.len() >= 2, "must go round the wall: {leg:?}");
        assert_eq!(*leg.last().unwrap(), goals[0], "docks at the clicked point");
        let t0 = t0.unwrap();
        assert!(!t0.docking && t0.waypoint == 0);
        // Standing on the first waypoint switches to the next.
        let (t1, e1) = s.update(0.1, leg[0], mpp, &cfg, &p).unwrap();
        assert!(
            matches!(
                e1,
                RouteEvent::Switched {
                    goal: 0,
                    waypoint: 0
                }
            ),
            "{e1:?}"
        );
        assert_eq!(t1.unwrap().waypoint, 1);
        // Jump to each waypoint in turn until the goal is the target.
        let mut t = 0.2;
        for w in &leg[1..leg.len() - 1] {
            s.update(t, *w, mpp, &cfg, &p).unwrap();
            t += 0.1;
        }
        // At the goal (0.03 m off, within the 0.05 m radius): docked only after 2 s.
        let near = [goals[0][0] + 3.0, goals[0][1]];
        let (a, ea) = s.update(10.0, near, mpp, &cfg, &p).unwrap();
        assert!(a.unwrap().docking && ea == RouteEvent::None);
        let (_, eb) = s.update(11.5, near, mpp, &cfg, &p).unwrap();
        assert_eq!(eb, RouteEvent::None);
        // Stepping out of the holding radius (0.2 m > 0.15 m) resets the settling clock.
        s.update(11.6, [goals[0][0] + 20.0, goals[0][1]], mpp, &cfg, &p)
            .unwrap();
        // Held 0.08 m off (inside the holding radius, outside the docking radius) for 3 s:
        // the mean is off, so not docked.
        let off = [goals[0][0] + 8.0, goals[0][1]];
        for k in 0..=30 {
            let (_, e) = s.update(12.0 + 0.1 * k as f64, off, mpp, &cfg, &p).unwrap();
            assert_eq!(e, RouteEvent::None, "{k}");
        }
        // Then at the goal, 0.03 m off, swinging once to 0.12 m on the other side (as a wave
        // swings the image centre): the mean over the last 2 s decides, and it is within.
        s.update(20.0, [goals[0][0] + 20.0, goals[0][1]], mpp, &cfg, &p)
            .unwrap();
        s.update(20.1, near, mpp, &cfg, &p).unwrap();
        let (_, ec) = s.update(22.0, near, mpp, &cfg, &p).unwrap();
        assert_eq!(ec, RouteEvent::None, "1.9 s held");
        let far_side = [goals[0][0] - 12.0, goals[0][1]];
        let (_, ed) = s.update(22.1, far_side, mpp, &cfg, &p).unwrap();
        assert_eq!(ed, RouteEvent::Docked { goal: 0 });
        // The next goal is planned from where the vehicle is now.
        let (_, ee) = s.update(22.2, near, mpp, &cfg, &p).unwrap();
        assert!(matches!(ee, RouteEvent::Planned { goal: 1, .. }));
        assert_eq!(*s.leg().last().unwrap(), goals[1]);
        assert_eq!(s.docked(), &[0]);
    }

    #[test]
    fn goals_off_the_valid_region_are_named() {
        let (p, _) = planner();
        assert!(p.check("goal", [10.0, 10.0]).is_ok());
        for bad in [[40.0, 10.0], [-5.0, 3.0], [500.0, 10.0], [f64::NAN, 1.0]] {
            let e = p.check("goal", bad).unwrap_err();
            assert!(matches!(e, ControlError::OutsideMap { .. }), "{bad:?}: {e}");
        }
    }
}
