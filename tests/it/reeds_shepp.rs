//! Reeds-Shepp curves: endpoints, sampling geometry, metric properties,
//! closed-form cases and coverage of the 48 words.

use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use ridgeline::plan::reeds_shepp::{self as rs, RsPath, Steer};
use ridgeline::plan::{Pose, wrap_angle};
use std::collections::{BTreeMap, BTreeSet};
use std::f64::consts::{FRAC_PI_2, PI};

/// Endpoint tolerance, metres and radians.
const TOL: f64 = 1e-6;

/// The 48 signed words of the sufficient family, written out by hand from
/// Reeds & Shepp's list (one line per family).
const ALL_WORDS: [&str; 48] = [
    // C|C|C, C|CC, CC|C
    "L+R-L+",
    "L+R-L-",
    "L-R-L+",
    "L-R+L-",
    "L-R+L+",
    "L+R+L-", //
    "R+L-R+",
    "R+L-R-",
    "R-L-R+",
    "R-L+R-",
    "R-L+R+",
    "R+L+R-", //
    // CSC
    "L+S+L+",
    "L-S-L-",
    "R+S+R+",
    "R-S-R-",
    "L+S+R+",
    "L-S-R-",
    "R+S+L+",
    "R-S-L-",
    // CCu|CuC
    "L+R+L-R-",
    "L-R-L+R+",
    "R+L+R-L-",
    "R-L-R+L+", //
    // C|CuCu|C
    "L+R-L-R+",
    "L-R+L+R-",
    "R+L-R-L+",
    "R-L+R+L-", //
    // C|Cπ/2 S C
    "L+R-S-L-",
    "L-R+S+L+",
    "R+L-S-R-",
    "R-L+S+R+", //
    "L+R-S-R-",
    "L-R+S+R+",
    "R+L-S-L-",
    "R-L+S+L+", //
    // C S Cπ/2|C
    "L-S-R-L+",
    "L+S+R+L-",
    "R-S-L-R+",
    "R+S+L+R-", //
    "R-S-R-L+",
    "R+S+R+L-",
    "L-S-L-R+",
    "L+S+L+R-", //
    // C|Cπ/2 S Cπ/2|C
    "L+R-S-L-R+",
    "L-R+S+L+R-",
    "R+L-S-R-L+",
    "R-L+S+R+L-",
];

fn random_pose(rng: &mut ChaCha8Rng, span: f64) -> Pose {
    Pose::new(
        rng.random_range(-span..span),
        rng.random_range(-span..span),
        rng.random_range(-PI..PI),
    )
}

/// A start anywhere, a goal within ±`span` radii of it, any headings.
fn random_query(rng: &mut ChaCha8Rng, span: f64) -> (Pose, Pose, f64) {
    let radius = rng.random_range(0.2..4.0);
    let start = random_pose(rng, 20.0);
    let offset = random_pose(rng, span * radius);
    let goal = Pose::new(start.x + offset.x, start.y + offset.y, offset.yaw);
    (start, goal, radius)
}

fn assert_pose_near(p: Pose, q: Pose, tol: f64, what: &str) {
    let dist = (p.x - q.x).hypot(p.y - q.y);
    let dyaw = wrap_angle(p.yaw - q.yaw).abs();
    assert!(
        dist <= tol && dyaw <= tol,
        "{what}: {p:?} vs {q:?} (distance {dist:e} m, yaw {dyaw:e} rad)"
    );
}

/// The path lengths at which `sample` should emit, built independently from
/// the segment list: 0, every k·step not within 1e-9·step of a join, every
/// join and the end.
fn expected_sample_lengths(path: &RsPath, step: f64) -> Vec<f64> {
    let mut joins = vec![0.0];
    for s in path.segments() {
        joins.push(joins.last().unwrap() + s.length_m.abs());
    }
    let end = *joins.last().unwrap();
    let tol = step * 1e-9;
    let mut out = joins.clone();
    let mut k = 1u64;
    while (k as f64) * step < end - tol {
        let s = (k as f64) * step;
        if joins.iter().all(|j| (s - j).abs() > tol) {
            out.push(s);
        }
        k += 1;
    }
    out.sort_by(f64::total_cmp);
    if path.segments().is_empty() {
        out.truncate(1);
    }
    out
}

/// Samples `path` from `start` and checks: the last sample is `goal`; every
/// sample is the pose `pose_at` gives for the expected path length, with the
/// same direction; consecutive samples are at most `step` apart; each pair
/// of consecutive samples lies on a straight or on an arc of the path's
/// radius, driven in the direction the later sample reports. Returns the
/// number of samples.
fn check_sampling(path: &RsPath, start: Pose, goal: Pose, step: f64) -> usize {
    let r = path.radius_m();
    let expected = expected_sample_lengths(path, step);
    let mut samples = Vec::with_capacity(expected.len());
    path.sample(start, step, |p, d| samples.push((p, d)));
    assert_eq!(samples.len(), expected.len(), "{path}: sample count");
    let last = samples.last().unwrap().0;
    assert_pose_near(last, goal, TOL, &format!("{path}: sampled end"));
    assert_pose_near(
        path.pose_at(start, path.length_m()).0,
        goal,
        TOL,
        &format!("{path}: pose_at(length)"),
    );
    for (&(p, d), &s) in samples.iter().zip(&expected) {
        let (q, dq) = path.pose_at(start, s);
        assert_pose_near(p, q, 1e-9, &format!("{path}: sample at s = {s}"));
        assert_eq!(d, dq, "{path}: direction at s = {s}");
    }
    for w in samples.windows(2) {
        let ((p, _), (q, d)) = (w[0], w[1]);
        let chord = (q.x - p.x).hypot(q.y - p.y);
        let turn = wrap_angle(q.yaw - p.yaw);
        assert!(
            chord <= step * (1.0 + 1e-9) + 1e-12,
            "{path}: samples {chord} apart, step {step}"
        );
        if chord < 1e-12 {
            continue;
        }
        // Direction of travel is the mean heading (reversed when backing up).
        let mid = p.yaw + 0.5 * turn;
        let along = ((q.x - p.x) * mid.cos() + (q.y - p.y) * mid.sin()) / chord;
        assert!(
            (along - f64::from(d)).abs() < 1e-6,
            "{path}: moving {along} along the heading, direction {d}"
        );
        if turn.abs() > 1e-12 {
            // On an arc of radius r the chord is 2 r sin(|Δθ|/2): curvature 1/r.
            let arc_chord = 2.0 * r * (0.5 * turn).abs().sin();
            assert!(
                (chord - arc_chord).abs() < 1e-9 * r.max(1.0),
                "{path}: chord {chord} for a turn {turn} at radius {r}"
            );
            assert!(r * turn.abs() <= step * (1.0 + 1e-9) + 1e-12);
        }
    }
    samples.len()
}

fn check_path_shape(path: &RsPath, radius: f64) {
    assert!(path.segments().len() <= 5);
    assert_eq!(path.radius_m(), radius);
    let sum: f64 = path.segments().iter().map(|s| s.length_m.abs()).sum();
    assert!((sum - path.length_m()).abs() <= 1e-12 * sum.max(1.0));
    for s in path.segments() {
        assert!(
            s.length_m.abs() > 1e-10 * radius,
            "zero-length segment kept: {path}"
        );
    }
    assert_eq!(path.word().len(), path.segments().len());
}

#[test]
fn shortest_and_every_candidate_reach_the_goal() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0001);
    let mut candidates = 0usize;
    for i in 0..3000 {
        let span = if i % 3 == 0 { 1.5 } else { 5.0 };
        let (start, goal, radius) = random_query(&mut rng, span);
        let step = radius * rng.random_range(0.05..1.5);
        let best = rs::shortest(start, goal, radius).expect("finite query");
        check_path_shape(&best, radius);
        check_sampling(&best, start, goal, step);
        rs::for_each_candidate(start, goal, radius, |p| {
            candidates += 1;
            check_path_shape(&p, radius);
            check_sampling(&p, start, goal, 2.0 * step);
        });
    }
    assert!(candidates > 3000 * 4, "only {candidates} candidates");
}

#[test]
fn shortest_is_the_least_candidate() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0002);
    for _ in 0..3000 {
        let (start, goal, radius) = random_query(&mut rng, 5.0);
        let best = rs::shortest(start, goal, radius).unwrap();
        let len = rs::shortest_length(start, goal, radius).unwrap();
        assert!((len - best.length_m()).abs() <= 1e-12 * len.max(1.0));
        let mut least = f64::INFINITY;
        rs::for_each_candidate(start, goal, radius, |p| {
            assert!(
                best.length_m() <= p.length_m() + 1e-12,
                "{best} longer than candidate {p}"
            );
            least = least.min(p.length_m());
        });
        assert!((least - best.length_m()).abs() <= 1e-12 * least.max(1.0));
    }
}

#[test]
fn length_is_symmetric() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0003);
    for _ in 0..5000 {
        let (a, b, r) = random_query(&mut rng, 5.0);
        let ab = rs::shortest_length(a, b, r).unwrap();
        let ba = rs::shortest_length(b, a, r).unwrap();
        assert!(
            (ab - ba).abs() <= 1e-9 * ab.max(r),
            "{ab} vs {ba} for {a:?} {b:?} r {r}"
        );
    }
}

#[test]
fn length_is_invariant_under_rigid_motion_and_scales_with_the_radius() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0004);
    for _ in 0..5000 {
        let (a, b, r) = random_query(&mut rng, 5.0);
        let d = rs::shortest_length(a, b, r).unwrap();
        // Rotate by α about the origin, then translate.
        let alpha = rng.random_range(-PI..PI);
        let (tx, ty) = (rng.random_range(-30.0..30.0), rng.random_range(-30.0..30.0));
        let (s, c) = alpha.sin_cos();
        let move_pose = |p: Pose| {
            Pose::new(
                c * p.x - s * p.y + tx,
                s * p.x + c * p.y + ty,
                p.yaw + alpha,
            )
        };
        let moved = rs::shortest_length(move_pose(a), move_pose(b), r).unwrap();
        assert!((moved - d).abs() <= 1e-9 * d.max(r), "{moved} vs {d}");
        let k = rng.random_range(0.1..10.0);
        let scale = |p: Pose| Pose::new(k * p.x, k * p.y, p.yaw);
        let scaled = rs::shortest_length(scale(a), scale(b), k * r).unwrap();
        assert!(
            (scaled - k * d).abs() <= 1e-9 * (k * d).max(k * r),
            "{scaled} vs {k} × {d}"
        );
        // Winding the headings by whole turns changes nothing either.
        let wound = Pose::new(b.x, b.y, b.yaw + 4.0 * PI);
        let w = rs::shortest_length(a, wound, r).unwrap();
        assert!((w - d).abs() <= 1e-9 * d.max(r));
    }
}

#[test]
fn triangle_inequality() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0005);
    for _ in 0..5000 {
        let r = rng.random_range(0.2..4.0);
        let span = 4.0 * r;
        let a = random_pose(&mut rng, span);
        let b = random_pose(&mut rng, span);
        let c = random_pose(&mut rng, span);
        let d = |p, q| rs::shortest_length(p, q, r).unwrap();
        let (ac, ab, bc) = (d(a, c), d(a, b), d(b, c));
        assert!(ac <= ab + bc + 1e-9, "{ac} > {ab} + {bc}");
    }
}

#[test]
fn length_is_at_least_the_distance_and_the_turn() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0006);
    for _ in 0..5000 {
        let (a, b, r) = random_query(&mut rng, 5.0);
        let d = rs::shortest_length(a, b, r).unwrap();
        let dist = (b.x - a.x).hypot(b.y - a.y);
        let turn = wrap_angle(b.yaw - a.yaw).abs() * r;
        assert!(
            d >= dist - 1e-9 && d >= turn - 1e-9,
            "{d} < {dist} or {turn}"
        );
    }
}

/// Cases proptest once shrank to (joins recognised by `pose_at` up to
/// rounding, before it used the same running sums as `sample`).
#[test]
fn former_proptest_failures() {
    let start = Pose::new(0.0, 0.0, 0.0);
    let goal = Pose::new(0.0, 0.0, -0.0027379877342244025);
    check_sampling(&rs::shortest(start, goal, 1.0).unwrap(), start, goal, 0.1);
    let start = Pose::new(0.0, 18.90352876276685, 9.606154905017636);
    let goal = Pose::new(45.89473806962123, 49.237117971534325, 0.0);
    let p = rs::shortest(start, goal, 0.1).unwrap();
    check_sampling(&p, start, goal, 0.001);
}

#[test]
fn straight_ahead_and_straight_back() {
    let start = Pose::new(1.0, -2.0, 0.7);
    let (s, c) = start.yaw.sin_cos();
    for (d, word) in [(5.0, "S+"), (-3.5, "S-"), (0.01, "S+")] {
        let goal = Pose::new(start.x + d * c, start.y + d * s, start.yaw);
        let p = rs::shortest(start, goal, 2.0).unwrap();
        assert_eq!(p.word().to_string(), word);
        assert!((p.length_m() - f64::abs(d)).abs() < 1e-12);
        assert_eq!(p.segments()[0].steer, Steer::Straight);
        check_sampling(&p, start, goal, 0.3);
    }
}

#[test]
fn quarter_circles() {
    let r = 1.7;
    let start = Pose::new(0.0, 0.0, 0.0);
    let cases = [
        (Pose::new(r, r, FRAC_PI_2), "L+"),
        (Pose::new(r, -r, -FRAC_PI_2), "R+"),
        (Pose::new(-r, r, -FRAC_PI_2), "L-"),
        (Pose::new(-r, -r, FRAC_PI_2), "R-"),
    ];
    for (goal, word) in cases {
        let p = rs::shortest(start, goal, r).unwrap();
        assert_eq!(p.word().to_string(), word);
        assert!((p.length_m() - FRAC_PI_2 * r).abs() < 1e-12);
        assert!((rs::shortest_length(start, goal, r).unwrap() - FRAC_PI_2 * r).abs() < 1e-12);
        check_sampling(&p, start, goal, 0.1);
    }
}

/// Turning round on the spot: heading π, no displacement. Every path must
/// turn by at least π, so π·R is a lower bound, and C|C|C with three arcs
/// of π/3 (e.g. L+R−L+: centres (0, 1), (√3, 0), (0, −1)) attains it.
#[test]
fn turn_round_on_the_spot() {
    for r in [1.0, 0.35, 3.0] {
        let start = Pose::new(2.0, 1.0, -0.4);
        let goal = Pose::new(2.0, 1.0, -0.4 + PI);
        let p = rs::shortest(start, goal, r).unwrap();
        assert!((p.length_m() - PI * r).abs() < 1e-9, "{p}");
        assert_eq!(p.segments().len(), 3, "{p}");
        for s in p.segments() {
            assert_ne!(s.steer, Steer::Straight);
            assert!((s.length_m.abs() - PI / 3.0 * r).abs() < 1e-9, "{p}");
        }
        check_sampling(&p, start, goal, 0.05);
    }
}

#[test]
fn start_equal_to_goal_is_the_empty_path() {
    let start = Pose::new(3.0, -1.0, 2.0);
    for goal in [start, Pose::new(3.0, -1.0, 2.0 + 2.0 * PI)] {
        let p = rs::shortest(start, goal, 1.5).unwrap();
        assert_eq!(p.length_m(), 0.0);
        assert!(p.segments().is_empty());
        assert!(p.word().is_empty());
        assert_eq!(p.word().to_string(), "0");
        assert_eq!(rs::shortest_length(start, goal, 1.5), Some(0.0));
        let mut n = 0;
        p.sample(start, 0.1, |q, d| {
            n += 1;
            assert_eq!(d, 1);
            assert_pose_near(q, start, 0.0, "empty path sample");
        });
        assert_eq!(n, 1);
        assert_pose_near(p.pose_at(start, 1.0).0, start, 0.0, "pose_at");
    }
}

#[test]
fn pose_at_clamps_and_joins_belong_to_the_ending_segment() {
    let start = Pose::new(0.0, 0.0, 0.0);
    // A cusp: some forward and some reverse segment.
    let goal = Pose::new(0.5, 0.3, 2.5);
    let p = rs::shortest(start, goal, 1.0).unwrap();
    let segs = p.segments();
    assert!(segs.len() >= 2, "{p}");
    assert_pose_near(p.pose_at(start, -1.0).0, start, 1e-12, "s < 0");
    assert_pose_near(p.pose_at(start, f64::NAN).0, start, 1e-12, "NaN");
    assert_pose_near(p.pose_at(start, 1e9).0, goal, TOL, "s > length");
    assert_eq!(p.pose_at(start, 0.0).1, segs[0].direction());
    let join = segs[0].length_m.abs();
    assert_eq!(p.pose_at(start, join).1, segs[0].direction());
    assert_eq!(p.pose_at(start, join + 1e-9).1, segs[1].direction());
    assert_eq!(
        p.pose_at(start, p.length_m()).1,
        segs.last().unwrap().direction()
    );
}

#[test]
fn sampling_without_a_usable_step_gives_joins_and_end() {
    let start = Pose::new(1.0, 2.0, 3.0);
    let goal = Pose::new(-1.0, 0.5, -2.0);
    let p = rs::shortest(start, goal, 0.8).unwrap();
    for step in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e6] {
        let mut n = 0;
        let mut last = start;
        p.sample(start, step, |q, _| {
            n += 1;
            last = q;
        });
        assert_eq!(n, p.segments().len() + 1, "step {step}");
        assert_pose_near(last, goal, TOL, "end");
    }
    // A tiny step: the end is still exact.
    check_sampling(&p, start, goal, 1e-4);
}

#[test]
fn invalid_inputs_give_none() {
    let a = Pose::new(0.0, 0.0, 0.0);
    let b = Pose::new(1.0, 1.0, 1.0);
    for (s, g, r) in [
        (a, b, 0.0),
        (a, b, -1.0),
        (a, b, f64::NAN),
        (a, b, f64::INFINITY),
        (Pose::new(f64::NAN, 0.0, 0.0), b, 1.0),
        (a, Pose::new(0.0, f64::INFINITY, 0.0), 1.0),
        (a, Pose::new(0.0, 0.0, f64::NAN), 1.0),
        (Pose::new(-1e308, 0.0, 0.0), Pose::new(1e308, 0.0, 0.0), 1.0),
        (a, b, 1e-320),
    ] {
        assert!(rs::shortest(s, g, r).is_none(), "{s:?} {g:?} {r}");
        assert!(rs::shortest_length(s, g, r).is_none());
        rs::for_each_candidate(s, g, r, |_| panic!("candidate for an invalid query"));
    }
}

#[test]
fn extreme_finite_inputs_do_not_panic() {
    let a = Pose::new(1e12, -1e12, 1e9);
    let b = Pose::new(-1e12, 1e12, -1e9);
    for r in [1e-6, 1.0, 1e12] {
        let p = rs::shortest(a, b, r).unwrap();
        assert!(p.length_m().is_finite());
        let d = (b.x - a.x).hypot(b.y - a.y);
        assert!(p.length_m() >= d * (1.0 - 1e-12));
    }
    let p = rs::shortest(
        Pose::new(0.0, 0.0, 0.0),
        Pose::new(1e-300, 0.0, 1e-300),
        1.0,
    )
    .unwrap();
    assert!(p.length_m() < 1e-9);
}

#[test]
fn display() {
    let start = Pose::new(0.0, 0.0, 0.0);
    let p = rs::shortest(start, Pose::new(2.0, 2.0, FRAC_PI_2), 1.0).unwrap();
    let text = p.to_string();
    assert!(text.contains("m"), "{text}");
    let w = p.word();
    assert_eq!(format!("{w}"), w.as_str());
}

/// Every one of the 48 words occurs as a candidate, no other word does, and
/// most of them are the shortest somewhere (positions within ±5 radii, any
/// headings).
#[test]
fn coverage_of_the_48_words() {
    let mut rng = ChaCha8Rng::seed_from_u64(0x5eed_0007);
    let mut seen = BTreeSet::new();
    let mut winners: BTreeMap<String, usize> = BTreeMap::new();
    let queries = 40_000;
    for i in 0..queries {
        let (start, goal, radius) = random_query(&mut rng, 5.0);
        if i < 10_000 {
            rs::for_each_candidate(start, goal, radius, |p| {
                seen.insert(p.word().to_string());
            });
        }
        let w = rs::shortest(start, goal, radius)
            .unwrap()
            .word()
            .to_string();
        *winners.entry(w).or_default() += 1;
    }
    let expected: BTreeSet<String> = ALL_WORDS.iter().map(|w| w.to_string()).collect();
    assert_eq!(expected.len(), 48);
    let missing: Vec<_> = expected.difference(&seen).collect();
    let extra: Vec<_> = seen.difference(&expected).collect();
    assert!(
        missing.is_empty() && extra.is_empty(),
        "missing {missing:?}, extra {extra:?}"
    );
    assert_eq!(seen.len(), 48);
    let won: Vec<_> = winners.keys().filter(|w| expected.contains(*w)).collect();
    println!(
        "{} of 48 words won as shortest over {queries} queries: {winners:?}",
        won.len()
    );
    assert!(
        won.len() >= 40,
        "only {} words ever won: {winners:?}",
        won.len()
    );
    assert!(winners.keys().all(|w| expected.contains(w)), "{winners:?}");
}

proptest! {
    #[test]
    fn prop_shortest_reaches_the_goal(
        x0 in -50.0..50.0f64, y0 in -50.0..50.0f64, yaw0 in -10.0..10.0f64,
        x1 in -50.0..50.0f64, y1 in -50.0..50.0f64, yaw1 in -10.0..10.0f64,
        radius in 0.1..10.0f64, step_frac in 0.01..2.0f64,
    ) {
        let start = Pose::new(x0, y0, yaw0);
        let goal = Pose::new(x1, y1, yaw1);
        let p = rs::shortest(start, goal, radius).unwrap();
        check_path_shape(&p, radius);
        let step = (step_frac * radius).max(p.length_m() / 2000.0);
        check_sampling(&p, start, goal, step);
        let d = (x1 - x0).hypot(y1 - y0);
        prop_assert!(p.length_m() >= d - 1e-9);
        prop_assert!(p.length_m() >= wrap_angle(yaw1 - yaw0).abs() * radius - 1e-9);
    }

    #[test]
    fn prop_near_goals_reach_the_goal(
        dx in -3.0..3.0f64, dy in -3.0..3.0f64, yaw1 in -PI..PI,
    ) {
        // Goals within a few radii, where the multi-cusp words live.
        let start = Pose::new(0.0, 0.0, 0.0);
        let goal = Pose::new(dx, dy, yaw1);
        let p = rs::shortest(start, goal, 1.0).unwrap();
        check_sampling(&p, start, goal, 0.1);
        rs::for_each_candidate(start, goal, 1.0, |c| {
            check_sampling(&c, start, goal, 0.25);
        });
    }
}

/// Lengths from an independent implementation (OMPL), kept as data: a wrong
/// or missing curve family would make some shortest length differ.
#[test]
fn lengths_agree_with_an_independent_implementation() {
    let text = include_str!("../data/reeds_shepp_ompl.txt");
    let mut checked = 0;
    for line in text
        .lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
    {
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|f| f.parse().unwrap())
            .collect();
        let (a, b) = (Pose::new(v[0], v[1], v[2]), Pose::new(v[3], v[4], v[5]));
        let ours = rs::shortest(a, b, v[6]).unwrap().length_m();
        assert!(
            (ours - v[7]).abs() <= 1e-8 * v[7].max(1.0),
            "{line}: ours {ours}"
        );
        checked += 1;
    }
    assert_eq!(checked, 60);
}
