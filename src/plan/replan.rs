//! The replanning policy (docs/runtime.md, the planner): when the firmware
//! plans again, whether a new route replaces the one followed, where a goal
//! beyond the rolling map is approached from, and how a route that turned
//! lethal is cut short. Plain functions on plain data: the planner stage
//! owns the bus, the search and the clock; every rule of the policy is here
//! and tested here.

use crate::config::ReplanConfig;
use crate::plan::cost::CostWeights;
use crate::plan::hybrid_astar::PlanError;
use crate::plan::{PathPose, Pose};
use crate::terrain::{Grid, GridGeometry};

/// Why the planner planned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Trigger {
    /// A new goal.
    Goal,
    /// The path crosses a lethal cell of a newer map.
    Lethal,
    /// The rest of the path costs `replan.costlier_ratio` times more.
    Costlier,
    /// The robot is `replan.stray_m` off its path.
    Strayed,
    /// Near the intermediate goal on the map's edge: on toward the goal.
    Onward,
    /// The last plan for this goal failed: try again.
    Retry,
}

impl Trigger {
    const ALL: [Self; 6] = [
        Self::Goal,
        Self::Lethal,
        Self::Costlier,
        Self::Strayed,
        Self::Onward,
        Self::Retry,
    ];

    /// Its code in a message (1…6).
    pub fn code(self) -> u8 {
        Self::ALL
            .iter()
            .position(|&t| t == self)
            .map_or(0, |i| i as u8 + 1)
    }

    pub fn from_code(code: u8) -> Option<Self> {
        Self::ALL.get(usize::from(code).checked_sub(1)?).copied()
    }

    /// Its name in logs and CSV.
    pub fn name(self) -> &'static str {
        match self {
            Self::Goal => "goal",
            Self::Lethal => "lethal",
            Self::Costlier => "costlier",
            Self::Strayed => "strayed",
            Self::Onward => "onward",
            Self::Retry => "retry",
        }
    }
}

/// The route followed.
#[derive(Debug, Clone, PartialEq)]
pub struct Route {
    pub plan_id: u64,
    pub goal_seq: u64,
    pub reaches_goal: bool,
    /// Cut short before ground that turned lethal, no way around found yet.
    pub truncated: bool,
    pub poses: Vec<PathPose>,
    /// Cost from each pose to the end on the map it was planned on (or the
    /// map the hysteresis last kept it on).
    pub rest_cost: Vec<f64>,
}

/// A cost map as the policy prices a route on it: eq. 17 along the
/// route's centre line, off the map at C_max.
#[derive(Debug, Clone, Copy)]
pub struct Pricing<'a> {
    pub cost: &'a Grid<f64>,
    pub weights: CostWeights,
    pub c_max: f64,
}

impl Pricing<'_> {
    /// Cost from pose `from` to the end of `poses` (+∞: its centre line
    /// crosses a lethal cell; off the map counts as C_max). The footprint
    /// is not checked here: a check by the footprint's inscribed circle
    /// fired on the planner's own fresh routes in scenario B and made it
    /// replan back and forth.
    pub fn rest(&self, poses: &[PathPose], from: usize) -> f64 {
        let mut total = 0.0;
        for w in poses[from.min(poses.len())..].windows(2) {
            let c = self
                .cost
                .at_world(w[1].x, w[1].y)
                .copied()
                .unwrap_or(self.c_max);
            if c.is_infinite() {
                return f64::INFINITY;
            }
            total += self
                .weights
                .step_cost((w[1].x - w[0].x).hypot(w[1].y - w[0].y), c);
        }
        total
    }

    /// [`rest`](Self::rest) from every pose, in one pass.
    pub fn rests(&self, poses: &[PathPose]) -> Vec<f64> {
        let mut rest = vec![0.0; poses.len()];
        for i in (0..poses.len().saturating_sub(1)).rev() {
            rest[i] = rest[i + 1] + self.rest(&poses[i..i + 2], 0);
        }
        rest
    }

    /// Whether the ground at (x, y) is lethal or off the map.
    fn lethal(&self, p: &PathPose) -> bool {
        self.cost.at_world(p.x, p.y).is_none_or(|c| c.is_infinite())
    }
}

/// The pose of `poses` nearest the robot: its index and the robot's
/// distance from it (`(0, ∞)` for no poses).
pub fn nearest(poses: &[PathPose], pose: Pose) -> (usize, f64) {
    poses
        .iter()
        .enumerate()
        .map(|(i, p)| (i, (p.x - pose.x).hypot(p.y - pose.y)))
        .fold((0, f64::INFINITY), |a, b| if b.1 < a.1 { b } else { a })
}

/// What the planner knows when it asks whether to plan again.
#[derive(Debug, Clone, Copy)]
pub struct Moment<'a> {
    pub pose: Pose,
    /// The map just received, priced (None: no new map this round).
    pub new_map: Option<Pricing<'a>>,
    pub now_ns: u64,
    /// When it last planned for this goal.
    pub last_plan_ns: Option<u64>,
}

/// Whether to plan again, and why (a new goal is the caller's own
/// trigger, [`Trigger::Goal`], ahead of these). In order:
///
/// * no route (the last plan failed): retry, at most once per
///   `min_interval_s`;
/// * on a new map, a route crossing lethal ground: at once, whenever the
///   last plan was;
/// * on a new map, a route cut short before lethal ground: retry, rested;
/// * on a new map, the rest of the route `costlier_ratio` times what it
///   cost when planned: rested;
/// * the robot `stray_m` off its route: rested;
/// * an intermediate goal's route nearer than `intermediate_replan_m` to
///   its end: on toward the goal, rested.
pub fn trigger(r: &ReplanConfig, route: Option<&Route>, m: &Moment) -> Option<Trigger> {
    let rested = m
        .last_plan_ns
        .is_none_or(|t| m.now_ns.saturating_sub(t) as f64 * 1e-9 >= r.min_interval_s);
    let Some(route) = route.filter(|r| !r.poses.is_empty()) else {
        return rested.then_some(Trigger::Retry);
    };
    let (i, off) = nearest(&route.poses, m.pose);
    if let Some(map) = &m.new_map {
        let rest = map.rest(&route.poses, i);
        if rest.is_infinite() {
            return Some(Trigger::Lethal);
        }
        if route.truncated {
            return rested.then_some(Trigger::Retry);
        }
        if rested && rest > r.costlier_ratio * route.rest_cost[i].max(1e-9) {
            return Some(Trigger::Costlier);
        }
    }
    if !rested {
        return None;
    }
    if off > r.stray_m {
        return Some(Trigger::Strayed);
    }
    let end = route.poses[route.poses.len() - 1];
    let to_end = (end.x - m.pose.x).hypot(end.y - m.pose.y);
    if !route.reaches_goal && to_end < r.intermediate_replan_m {
        return Some(Trigger::Onward);
    }
    None
}

/// The hysteresis: whether a route planned because the current one got
/// costlier is *not* clearly cheaper, so the current one is kept. A
/// candidate replaces it only if it costs at most `adopt_fraction` of the
/// current route's rest, both priced on the same map.
pub fn keep_current(
    r: &ReplanConfig,
    route: &Route,
    pose: Pose,
    candidate: &[PathPose],
    map: &Pricing,
) -> bool {
    let (i, _) = nearest(&route.poses, pose);
    map.rest(candidate, 0) > r.adopt_fraction * map.rest(&route.poses, i)
}

/// What [`cut_short`] did to a route.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cut {
    /// No lethal ground ahead on the map: the route is as it was.
    Clear,
    /// Cut short: it now runs from the robot's place to `back_m` before
    /// the lethal ground, marked truncated and not reaching the goal.
    Cut,
    /// The robot is too near the lethal ground for anything to be left:
    /// the route is to be withdrawn.
    Withdrawn,
}

/// A route that turned lethal, cut short at least `back_m` before its
/// first lethal (or off-map) pose ahead of the robot (the firmware uses
/// half a robot length and 0.5 m), so the robot stops there while the
/// planner tries again; at least two poses must be left, else it is
/// withdrawn.
pub fn cut_short(route: &mut Route, pose: Pose, map: &Pricing, back_m: f64) -> Cut {
    let (from, _) = nearest(&route.poses, pose);
    let Some(lethal) = route.poses[from..].iter().position(|p| map.lethal(p)) else {
        return Cut::Clear;
    };
    let lethal = from + lethal;
    let mut end = lethal;
    let mut gone = 0.0;
    while end > from && gone < back_m {
        let (a, b) = (route.poses[end - 1], route.poses[end]);
        gone += (b.x - a.x).hypot(b.y - a.y);
        end -= 1;
    }
    if end < from + 2 {
        return Cut::Withdrawn;
    }
    // From the robot's place on: the tracker must not go back for the rest.
    route.poses.truncate(end + 1);
    route.rest_cost.truncate(end + 1);
    route.poses.drain(..from);
    route.rest_cost.drain(..from);
    route.reaches_goal = false;
    route.truncated = true;
    Cut::Cut
}

/// Why there is nowhere to plan to, and whether it is the goal's own pose
/// that is refused (in a lethal cell, colliding, not finite).
#[derive(Debug, Clone, PartialEq)]
pub struct NoTarget {
    pub why: String,
    pub goal_refused: bool,
}

impl From<String> for NoTarget {
    fn from(why: String) -> Self {
        Self {
            why,
            goal_refused: false,
        }
    }
}

impl From<&str> for NoTarget {
    fn from(why: &str) -> Self {
        why.to_string().into()
    }
}

/// Where to plan to, and whether it is the goal: the goal if it is on the
/// map (`edge_margin_m` inside its edge) — refused if the robot cannot stand
/// there — else the farthest pose on the line from the robot toward the
/// goal, inside the margin, where the robot can stand (an intermediate
/// goal, facing along the line). `stand` judges a pose on the map about to
/// be planned on (the planner's footprint check).
pub fn target(
    r: &ReplanConfig,
    map: &GridGeometry,
    robot: Pose,
    goal: Pose,
    mut stand: impl FnMut(&'static str, Pose) -> Option<PlanError>,
) -> Result<(Pose, bool), NoTarget> {
    let margin = r.edge_margin_m;
    let [x0, y0] = map.origin_m();
    let [w, h] = map.size_m();
    let (lo, hi) = (
        [x0 + margin, y0 + margin],
        [x0 + w - margin, y0 + h - margin],
    );
    if lo[0] >= hi[0] || lo[1] >= hi[1] {
        return Err(format!(
            "replan.edge_margin_m = {margin} leaves nothing of a {w} m × {h} m map"
        )
        .into());
    }
    let inside = |x: f64, y: f64| x >= lo[0] && x <= hi[0] && y >= lo[1] && y <= hi[1];
    if inside(goal.x, goal.y) {
        return match stand("goal", goal) {
            None => Ok((goal, true)),
            Some(e) => Err(NoTarget {
                why: e.to_string(),
                goal_refused: matches!(
                    e,
                    PlanError::InLethalCell { .. }
                        | PlanError::FootprintCollision { .. }
                        | PlanError::NotFinite { .. }
                ),
            }),
        };
    }
    // The line from the robot toward the goal, clipped to the margin's
    // rectangle (Liang–Barsky): s in [0, 1] along it.
    let (dx, dy) = (goal.x - robot.x, goal.y - robot.y);
    let mut s_max = 1.0f64;
    for (p, d, l, h) in [(robot.x, dx, lo[0], hi[0]), (robot.y, dy, lo[1], hi[1])] {
        if d > 0.0 {
            s_max = s_max.min((h - p) / d);
        } else if d < 0.0 {
            s_max = s_max.min((l - p) / d);
        }
    }
    let length = dx.hypot(dy);
    if !(s_max > 0.0 && length.is_finite()) {
        return Err("the robot is outside its own map's margin".into());
    }
    let yaw = dy.atan2(dx);
    // From there back toward the robot, one cell at a time (at most the
    // map's diagonal), the farthest pose the robot can stand at.
    let step = map.resolution_m() / length;
    let mut s = s_max;
    while s * length > 1.0 {
        let p = Pose::new(robot.x + dx * s, robot.y + dy * s, yaw);
        if stand("intermediate goal", p).is_none() {
            return Ok((p, false));
        }
        s -= step;
    }
    Err(format!(
        "no pose toward the goal ({:.1}, {:.1}) on the map where the robot can stand",
        goal.x, goal.y
    )
    .into())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 20 m × 20 m map of 0.5 m cells at the origin, cost 1 everywhere.
    fn map() -> Grid<f64> {
        Grid::filled(GridGeometry::new(40, 40, 0.5, [0.0, 0.0]).unwrap(), 1.0)
    }

    fn pricing(cost: &Grid<f64>) -> Pricing<'_> {
        Pricing {
            cost,
            weights: CostWeights {
                length: 1.0,
                risk: 10.0,
            },
            c_max: 10.0,
        }
    }

    /// A straight route along y = 10 from x = 2 to x = `to`, poses 0.25 m
    /// apart, priced on `cost`.
    fn route(cost: &Grid<f64>, to: f64, reaches_goal: bool) -> Route {
        let poses: Vec<PathPose> = (0..)
            .map(|i| 2.0 + 0.25 * f64::from(i))
            .take_while(|x| *x <= to + 1e-9)
            .map(|x| PathPose {
                x,
                y: 10.0,
                yaw: 0.0,
                dir: 1,
            })
            .collect();
        Route {
            plan_id: 1,
            goal_seq: 1,
            reaches_goal,
            truncated: false,
            rest_cost: pricing(cost).rests(&poses),
            poses,
        }
    }

    fn config() -> ReplanConfig {
        ReplanConfig::default()
    }

    fn at(x: f64, y: f64) -> Pose {
        Pose::new(x, y, 0.0)
    }

    /// A moment at `now_s`, the last plan at `last_s`.
    fn moment<'a>(pose: Pose, new_map: Option<Pricing<'a>>, now_s: f64, last_s: f64) -> Moment<'a> {
        Moment {
            pose,
            new_map,
            now_ns: (now_s * 1e9) as u64,
            last_plan_ns: Some((last_s * 1e9) as u64),
        }
    }

    #[test]
    fn trigger_codes_round_trip_and_zero_is_none() {
        for t in Trigger::ALL {
            assert_eq!(Trigger::from_code(t.code()), Some(t));
        }
        assert_eq!(Trigger::from_code(0), None);
        assert_eq!(Trigger::from_code(7), None);
    }

    #[test]
    fn without_a_route_it_retries_once_rested() {
        let r = config();
        let m = moment(at(2.0, 10.0), None, 10.5, 10.0);
        assert_eq!(trigger(&r, None, &m), None, "not rested");
        let m = moment(at(2.0, 10.0), None, 11.0, 10.0);
        assert_eq!(trigger(&r, None, &m), Some(Trigger::Retry));
        let never = Moment {
            last_plan_ns: None,
            ..m
        };
        assert_eq!(trigger(&r, None, &never), Some(Trigger::Retry));
    }

    #[test]
    fn a_route_on_a_calm_map_is_kept() {
        let cost = map();
        let route = route(&cost, 18.0, true);
        let m = moment(at(2.1, 10.1), Some(pricing(&cost)), 20.0, 10.0);
        assert_eq!(trigger(&config(), Some(&route), &m), None);
    }

    #[test]
    fn lethal_ground_ahead_replans_at_once_but_behind_does_not() {
        let mut cost = map();
        let route = route(&cost, 18.0, true);
        // Lethal ahead of the robot at x = 10, just after a plan.
        *cost
            .get_mut(cost.geometry().cell_of(10.1, 10.1).unwrap())
            .unwrap() = f64::INFINITY;
        let m = moment(at(3.0, 10.0), Some(pricing(&cost)), 10.1, 10.0);
        assert_eq!(trigger(&config(), Some(&route), &m), Some(Trigger::Lethal));
        // Behind the robot it does not matter.
        let m = moment(at(12.0, 10.0), Some(pricing(&cost)), 10.1, 10.0);
        assert_eq!(trigger(&config(), Some(&route), &m), None);
        // Without a new map the old verdict stands: nothing is judged.
        let m = moment(at(3.0, 10.0), None, 10.1, 10.0);
        assert_eq!(trigger(&config(), Some(&route), &m), None);
    }

    #[test]
    fn a_costlier_map_replans_once_rested_and_past_the_ratio() {
        let cheap = map();
        let route = route(&cheap, 18.0, true);
        let r = config();
        // Cost 1 → 1.5 everywhere: (1 + 15) / (1 + 10) = 1.45 > 1.3.
        let costly = Grid::filled(*cheap.geometry(), 1.5);
        let m = moment(at(2.0, 10.0), Some(pricing(&costly)), 20.0, 10.0);
        assert_eq!(trigger(&r, Some(&route), &m), Some(Trigger::Costlier));
        let m = moment(at(2.0, 10.0), Some(pricing(&costly)), 10.5, 10.0);
        assert_eq!(trigger(&r, Some(&route), &m), None, "not rested");
        // Cost 1 → 1.2: (1 + 12) / 11 = 1.18 < 1.3.
        let a_bit = Grid::filled(*cheap.geometry(), 1.2);
        let m = moment(at(2.0, 10.0), Some(pricing(&a_bit)), 20.0, 10.0);
        assert_eq!(trigger(&r, Some(&route), &m), None);
    }

    #[test]
    fn a_truncated_route_retries_on_each_new_map_once_rested() {
        let cost = map();
        let mut route = route(&cost, 18.0, false);
        route.truncated = true;
        let r = config();
        let m = moment(at(2.0, 10.0), Some(pricing(&cost)), 20.0, 10.0);
        assert_eq!(trigger(&r, Some(&route), &m), Some(Trigger::Retry));
        let m = moment(at(2.0, 10.0), Some(pricing(&cost)), 10.2, 10.0);
        assert_eq!(trigger(&r, Some(&route), &m), None);
    }

    #[test]
    fn straying_replans_once_rested() {
        let cost = map();
        let route = route(&cost, 18.0, true);
        let r = config();
        let off = at(5.0, 10.0 + r.stray_m + 0.1);
        let m = moment(off, None, 20.0, 10.0);
        assert_eq!(trigger(&r, Some(&route), &m), Some(Trigger::Strayed));
        let m = moment(off, None, 10.5, 10.0);
        assert_eq!(trigger(&r, Some(&route), &m), None);
        let near = at(5.0, 10.0 + r.stray_m - 0.1);
        let m = moment(near, None, 20.0, 10.0);
        assert_eq!(trigger(&r, Some(&route), &m), None);
    }

    #[test]
    fn near_an_intermediate_goal_it_plans_onward_but_not_near_the_goal() {
        let cost = map();
        let r = config();
        let to_intermediate = route(&cost, 12.0, false);
        let close = at(12.0 - r.intermediate_replan_m + 0.5, 10.0);
        let m = moment(close, None, 20.0, 10.0);
        assert_eq!(
            trigger(&r, Some(&to_intermediate), &m),
            Some(Trigger::Onward)
        );
        let far = at(12.0 - r.intermediate_replan_m - 0.5, 10.0);
        let m = moment(far, None, 20.0, 10.0);
        assert_eq!(trigger(&r, Some(&to_intermediate), &m), None);
        let to_goal = route(&cost, 12.0, true);
        let m = moment(close, None, 20.0, 10.0);
        assert_eq!(trigger(&r, Some(&to_goal), &m), None);
    }

    #[test]
    fn the_hysteresis_keeps_a_route_not_clearly_beaten() {
        let cost = map();
        let current = route(&cost, 18.0, true);
        let r = config();
        let robot = at(2.0, 10.0);
        // The same line again is not cheaper: kept.
        let same = current.poses.clone();
        assert!(keep_current(&r, &current, robot, &same, &pricing(&cost)));
        // A route 80 % as long (and as costly per metre) beats 0.85: taken.
        let shorter = route(&cost, 2.0 + 0.8 * 16.0, true);
        assert!(!keep_current(
            &r,
            &current,
            robot,
            &shorter.poses,
            &pricing(&cost)
        ));
        // 90 % is not clearly better.
        let bit_shorter = route(&cost, 2.0 + 0.9 * 16.0, true);
        assert!(keep_current(
            &r,
            &current,
            robot,
            &bit_shorter.poses,
            &pricing(&cost)
        ));
        // From halfway, the current route's rest is what counts.
        let halfway = at(10.0, 10.0);
        let rest_shorter = route(&cost, 2.0 + 0.5 * 16.0, true);
        assert!(keep_current(
            &r,
            &current,
            halfway,
            &rest_shorter.poses,
            &pricing(&cost)
        ));
    }

    #[test]
    fn a_lethal_route_is_cut_short_before_the_ground() {
        let mut cost = map();
        let mut route = route(&cost, 18.0, true);
        *cost
            .get_mut(cost.geometry().cell_of(12.1, 10.1).unwrap())
            .unwrap() = f64::INFINITY;
        let back = 1.0;
        let cut = cut_short(&mut route, at(4.0, 10.0), &pricing(&cost), back);
        assert_eq!(cut, Cut::Cut);
        assert!(route.truncated && !route.reaches_goal);
        assert_eq!(route.poses.len(), route.rest_cost.len());
        // From the robot's place…
        assert!((route.poses[0].x - 4.0).abs() < 1e-9);
        // …to at least `back` before the lethal cell (x from 12.0).
        let end = route.poses.last().unwrap().x;
        assert!(
            end <= 12.0 - back + 1e-9 && end > 12.0 - back - 0.5,
            "{end}"
        );
        // Nothing lethal is left on it.
        assert!(pricing(&cost).rest(&route.poses, 0).is_finite());
    }

    #[test]
    fn a_robot_at_the_lethal_ground_has_its_route_withdrawn() {
        let mut cost = map();
        let mut route = route(&cost, 18.0, true);
        *cost
            .get_mut(cost.geometry().cell_of(12.1, 10.1).unwrap())
            .unwrap() = f64::INFINITY;
        let before = route.clone();
        let cut = cut_short(&mut route, at(11.5, 10.0), &pricing(&cost), 1.0);
        assert_eq!(cut, Cut::Withdrawn);
        assert_eq!(route, before, "a withdrawn route is the caller's to drop");
        let cut = cut_short(&mut route, at(14.0, 10.0), &pricing(&cost), 1.0);
        assert_eq!(cut, Cut::Clear, "lethal ground behind the robot");
        assert_eq!(route, before);
    }

    #[test]
    fn a_goal_on_the_map_is_the_target_or_refused() {
        let cost = map();
        let r = config();
        let g = cost.geometry();
        let goal = Pose::new(15.0, 12.0, 1.0);
        let found = target(&r, g, at(2.0, 2.0), goal, |_, _| None);
        assert_eq!(found, Ok((goal, true)));
        let refused = target(&r, g, at(2.0, 2.0), goal, |_, p| {
            Some(PlanError::InLethalCell {
                which: "goal",
                x: p.x,
                y: p.y,
            })
        })
        .unwrap_err();
        assert!(refused.goal_refused, "{refused:?}");
    }

    #[test]
    fn a_goal_beyond_the_map_is_approached_inside_its_margin() {
        let cost = map();
        let r = config();
        let g = cost.geometry();
        let goal = Pose::new(60.0, 10.0, 0.0);
        let (p, reaches) = target(&r, g, at(5.0, 10.0), goal, |_, _| None).unwrap();
        assert!(!reaches);
        assert!((p.x - (20.0 - r.edge_margin_m)).abs() < 1e-9, "{p:?}");
        assert!((p.y - 10.0).abs() < 1e-9 && p.yaw.abs() < 1e-12);
        // Where the robot cannot stand near the edge, the next cell back.
        let wall = 20.0 - r.edge_margin_m - 0.2;
        let (p, _) = target(&r, g, at(5.0, 10.0), goal, |_, p| {
            (p.x > wall).then_some(PlanError::InLethalCell {
                which: "intermediate goal",
                x: p.x,
                y: p.y,
            })
        })
        .unwrap();
        assert!(p.x <= wall && p.x > wall - 0.5, "{p:?}");
        // Nowhere to stand: said, and not the goal's refusal.
        let none = target(&r, g, at(5.0, 10.0), goal, |_, p| {
            Some(PlanError::InLethalCell {
                which: "intermediate goal",
                x: p.x,
                y: p.y,
            })
        })
        .unwrap_err();
        assert!(!none.goal_refused && none.why.contains("no pose toward the goal"));
    }

    #[test]
    fn a_margin_wider_than_the_map_is_said() {
        let cost = map();
        let r = ReplanConfig {
            edge_margin_m: 10.0,
            ..config()
        };
        let e = target(&r, cost.geometry(), at(5.0, 5.0), at(9.0, 9.0), |_, _| None).unwrap_err();
        assert!(e.why.contains("edge_margin_m = 10"), "{}", e.why);
    }
}
