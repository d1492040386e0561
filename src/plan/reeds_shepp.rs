//! Reeds-Shepp curves: the shortest path between two poses for a car with
//! a minimum turning radius that may drive forwards and backwards
//! (J. A. Reeds and L. A. Shepp, "Optimal paths for a car that goes both
//! forwards and backwards", Pacific J. Math. 145(2), 1990).
//!
//! # Normalisation
//!
//! Every query is first expressed in the frame of the start pose and divided
//! by the turning radius R: the start becomes (0, 0, 0) and the goal
//! (x, y, φ) with x, y in radii and φ = wrap(goal yaw − start yaw). In that
//! frame a left arc of signed length t (radians = radii) moves the car from
//! heading θ to θ + t, a right arc to θ − t, a straight of length u by u
//! along the heading; a negative length means driving in reverse. The
//! formulas below work on (x, y, φ) together with sin φ and cos φ, which
//! are computed once per query. Lengths are multiplied by R again only
//! when a path is built.
//!
//! # Symmetries
//!
//! The paper's closed forms (§8) are written for words that start with a
//! forward left arc. The other words follow from the symmetries of the
//! problem:
//!
//! * time flip, (x, y, φ) → (−x, y, −φ): the same word driven the other way,
//!   every length negated;
//! * reflection, (x, y, φ) → (x, −y, −φ): the mirror image, left and right
//!   swapped;
//! * both, (x, y, φ) → (−x, −y, φ);
//! * backwards, (x, y, φ) → (x cos φ + y sin φ, x sin φ − y cos φ, φ): the
//!   path from the goal to the start, time-flipped, which reads the word
//!   with its segments in reverse order. Only the families that are not
//!   palindromes (C C C with its free last arc, and C C S C) need it.
//!
//! # Why 48 words
//!
//! Reeds and Shepp show that some shortest path is always among the
//! following families (C an arc, S a straight, | a change of direction, a
//! subscript u two arcs of equal length u, π/2 an arc of fixed length π/2):
//!
//! | family             | formulas            | words |
//! |--------------------|---------------------|------:|
//! | C\|C\|C, C\|CC, CC\|C | 8.3/8.4 (+ backwards) | 12 |
//! | CSC                | 8.1, 8.2            |     8 |
//! | CC_u\|C_uC         | 8.7                 |     4 |
//! | C\|C_uC_u\|C       | 8.8                 |     4 |
//! | C\|C_π/2 SC        | 8.9, 8.10           |     8 |
//! | CSC_π/2\|C         | 8.9, 8.10 backwards |     8 |
//! | C\|C_π/2 SC_π/2\|C | 8.11                |     4 |
//!
//! Each base formula gives one word starting with L+; the four sign
//! variants (identity, time flip, reflection, both) make four words of it,
//! and backwards makes four more for the non-palindromic families. C C C
//! gives three words per variant because its last arc may go either way
//! (L+R−L+ and L+R−L−) and the backwards reading adds L−R−L+. In total
//! 12 + 8 + 4 + 4 + 8 + 8 + 4 = 48 distinct signed words (counting only
//! paths whose segments all have nonzero length); [`for_each_candidate`]
//! yields every valid solution of every formula under every transform, and
//! [`shortest`] the shortest of them.
//!
//! # Zero-length segments
//!
//! Built paths ([`RsPath`]) omit segments shorter than 1e-10 radii, so the
//! straight path ahead is the one-segment word `S+` and start == goal is the
//! empty path of length 0. The reported length is the sum of the segments
//! kept, so [`shortest_length`] and [`RsPath::length_m`] agree up to
//! rounding.

use super::motion::Piece;
use super::{Pose, wrap_angle};
use std::f64::consts::{FRAC_PI_2, PI, TAU};
use std::fmt;

/// Tolerance, in radii, of the sign tests on segment lengths; segments no
/// longer than this are left out of built paths.
const EPS: f64 = 1e-10;

/// The goal is rejected if it lies further than this many turning radii from
/// the start: the closed forms square distances and would overflow.
const MAX_NORMALISED_DISTANCE: f64 = 1e150;

/// How the car steers along one segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Steer {
    /// Full left lock: an arc of the turning radius, counter-clockwise when
    /// driving forwards.
    Left,
    /// Wheels straight.
    Straight,
    /// Full right lock: an arc of the turning radius, clockwise when driving
    /// forwards.
    Right,
}

impl Steer {
    /// `L`, `S` or `R`.
    pub const fn letter(self) -> char {
        match self {
            Steer::Left => 'L',
            Steer::Straight => 'S',
            Steer::Right => 'R',
        }
    }

    /// Left and right exchanged (the reflection y → −y).
    const fn mirrored(self) -> Steer {
        match self {
            Steer::Left => Steer::Right,
            Steer::Straight => Steer::Straight,
            Steer::Right => Steer::Left,
        }
    }
}

/// One piece of a Reeds-Shepp path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// Steering held along the segment.
    pub steer: Steer,
    /// Signed arc length in metres: positive drives forwards, negative in
    /// reverse.
    pub length_m: f64,
}

impl Segment {
    /// The segment as a motion piece on arcs of radius `radius_m`: curvature
    /// +1/R (left), 0 or −1/R (right), the same signed length.
    pub fn piece(&self, radius_m: f64) -> Piece {
        let curvature = match self.steer {
            Steer::Left => 1.0 / radius_m,
            Steer::Straight => 0.0,
            Steer::Right => -1.0 / radius_m,
        };
        Piece::arc(curvature, self.length_m)
    }

    /// +1 for forwards, −1 for reverse (a zero length counts as forwards).
    pub fn direction(&self) -> i8 {
        if self.length_m < 0.0 { -1 } else { 1 }
    }
}

const NO_SEGMENT: Segment = Segment {
    steer: Steer::Straight,
    length_m: 0.0,
};

/// The signed word of a path, such as `L+S+R-`: one letter and one sign per
/// segment. A small `Copy` value that displays without allocating; the empty
/// path (start == goal) displays as `0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub struct Word {
    /// ASCII letter-sign pairs; bytes past `2 * len` are zero.
    text: [u8; 10],
    len: u8,
}

impl Word {
    fn from_segments(segments: &[Segment]) -> Word {
        let mut text = [0u8; 10];
        for (pair, s) in text.chunks_exact_mut(2).zip(segments) {
            pair[0] = s.steer.letter() as u8;
            pair[1] = if s.direction() < 0 { b'-' } else { b'+' };
        }
        Word {
            text,
            len: segments.len() as u8,
        }
    }

    /// The word as text, e.g. `"L+S+R-"`; empty for the empty path.
    pub fn as_str(&self) -> &str {
        // Only ASCII letters and signs are ever stored.
        std::str::from_utf8(&self.text[..2 * self.len as usize]).unwrap_or("")
    }

    /// Number of segments.
    pub fn len(&self) -> usize {
        self.len as usize
    }

    /// True for the empty path (start == goal).
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }
}

impl fmt::Display for Word {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_empty() {
            f.pad("0")
        } else {
            f.pad(self.as_str())
        }
    }
}

/// A Reeds-Shepp path: up to five segments of one turning radius. Plain
/// data, no heap. Segments shorter than 1e-10 turning radii are left out
/// (see the module documentation), so every kept segment has a nonzero
/// length and the empty path stands for start == goal.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RsPath {
    segments: [Segment; 5],
    count: u8,
    radius_m: f64,
    length_m: f64,
}

impl RsPath {
    /// The segments in driving order (lengths in metres, signed).
    pub fn segments(&self) -> &[Segment] {
        &self.segments[..self.count as usize]
    }

    /// Total length in metres: the sum of |segment length|.
    pub fn length_m(&self) -> f64 {
        self.length_m
    }

    /// Turning radius of the arcs, metres.
    pub fn radius_m(&self) -> f64 {
        self.radius_m
    }

    /// The signed word, e.g. `L+S+R-`.
    pub fn word(&self) -> Word {
        Word::from_segments(self.segments())
    }

    /// Pose after driving `s_m` metres of path length from `start` (`s_m`
    /// clamped to [0, length]; NaN counts as 0), with the direction of travel
    /// there: +1 forwards, −1 in reverse. A join between two segments
    /// belongs to the segment that ends there; s = 0 to the first segment.
    /// The yaw is wrapped into (−π, π]. Closed forms from the start of each
    /// segment, so there is no accumulated error.
    pub fn pose_at(&self, start: Pose, s_m: f64) -> (Pose, i8) {
        let s = if s_m.is_nan() {
            0.0
        } else {
            s_m.clamp(0.0, self.length_m)
        };
        let mut pose = start;
        let mut direction = self.segments().first().map_or(1, Segment::direction);
        // Joins are the running sums of |length| in driving order, the same
        // sums `sample` and `length_m` use, so a join is recognised exactly.
        let mut s0 = 0.0;
        for seg in self.segments() {
            direction = seg.direction();
            let s1 = s0 + seg.length_m.abs();
            if s <= s1 {
                let ds = f64::from(direction) * (s - s0);
                return (
                    wrapped(advance(pose, seg.steer, ds, self.radius_m)),
                    direction,
                );
            }
            pose = advance(pose, seg.steer, seg.length_m, self.radius_m);
            s0 = s1;
        }
        (wrapped(pose), direction)
    }

    /// Calls `f(pose, direction)` along the path from `start`: at path length
    /// s = 0, step, 2·step, …, at every join between segments (so that a
    /// change of direction shows as its own sample), and last at the end
    /// pose. Joins and the end are computed by closed forms from the start
    /// of their segment, so the end is exact to rounding (≈1e-15 relative)
    /// whatever the step. Between joins positions come from a rotation
    /// recurrence re-anchored every 32 samples. A sample within 1e-9·step of
    /// a join is replaced by the join. Direction and join conventions are
    /// those of [`RsPath::pose_at`]. A `step_m` that is not a positive finite
    /// number gives only the start, the joins and the end. Consecutive
    /// samples are at most `step_m` apart along the path (plus 1e-9·step).
    /// `f` is called about length / step + segments + 1 times. Allocates
    /// nothing.
    pub fn sample(&self, start: Pose, step_m: f64, mut f: impl FnMut(Pose, i8)) {
        let step_ok = step_m.is_finite() && step_m > 0.0;
        let tol = if step_ok { step_m * 1e-9 } else { 0.0 };
        let first_dir = self.segments().first().map_or(1, Segment::direction);
        f(wrapped(start), first_dir);
        let mut k: u64 = 1; // index of the next regular sample, at s = k·step
        let mut s0 = 0.0; // path length at the start of the segment
        let mut p0 = start; // pose at the start of the segment (yaw unwrapped)
        for seg in self.segments() {
            let dir = seg.direction();
            let s1 = s0 + seg.length_m.abs();
            if step_ok {
                k = sample_segment(p0, *seg, self.radius_m, s0, s1 - tol, step_m, k, &mut f);
            }
            let p1 = advance(p0, seg.steer, seg.length_m, self.radius_m);
            f(wrapped(p1), dir);
            if step_ok {
                while (k as f64) * step_m <= s1 + tol {
                    k += 1;
                }
            }
            s0 = s1;
            p0 = p1;
        }
    }

    /// Builds a path (metres) from a normalised candidate.
    fn from_candidate(c: &Candidate, radius_m: f64) -> RsPath {
        let mut segments = [NO_SEGMENT; 5];
        let mut count = 0usize;
        let mut length_m = 0.0;
        let n = c.n as usize;
        for i in 0..n {
            let j = if c.xf.reverse { n - 1 - i } else { i };
            let l = c.lens[j];
            if l.abs() <= EPS {
                continue;
            }
            let steer = if c.xf.reflect {
                c.word[j].mirrored()
            } else {
                c.word[j]
            };
            let length = if c.xf.flip { -l } else { l } * radius_m;
            segments[count] = Segment {
                steer,
                length_m: length,
            };
            length_m += length.abs();
            count += 1;
        }
        RsPath {
            segments,
            count: count as u8,
            radius_m,
            length_m,
        }
    }
}

impl fmt::Display for RsPath {
    /// E.g. `L+ 1.571 m, S+ 2.000 m (3.571 m, R = 1 m)`; the precision, if
    /// given, applies to the lengths (default 3).
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let p = f.precision().unwrap_or(3);
        if self.count == 0 {
            return write!(f, "empty path (0 m, R = {} m)", self.radius_m);
        }
        for (i, s) in self.segments().iter().enumerate() {
            let sign = if s.direction() < 0 { '-' } else { '+' };
            let sep = if i == 0 { "" } else { ", " };
            write!(
                f,
                "{sep}{}{sign} {:.p$} m",
                s.steer.letter(),
                s.length_m.abs()
            )?;
        }
        write!(f, " ({:.p$} m, R = {} m)", self.length_m, self.radius_m)
    }
}

fn wrapped(p: Pose) -> Pose {
    Pose::new(p.x, p.y, wrap_angle(p.yaw))
}

/// Pose after driving the signed length `ds` (metres) with `steer` from `p`
/// on arcs of radius `r`: the closed form of [`Piece::advance`].
fn advance(p: Pose, steer: Steer, ds: f64, r: f64) -> Pose {
    Segment {
        steer,
        length_m: ds,
    }
    .piece(r)
    .advance(p, ds)
}

/// Emits the regular samples s = k·step, k·step < `s_end`, of one segment
/// that starts at path length `s0` in pose `p0`; returns the next k.
#[allow(clippy::too_many_arguments)]
fn sample_segment(
    p0: Pose,
    seg: Segment,
    r: f64,
    s0: f64,
    s_end: f64,
    step: f64,
    mut k: u64,
    f: &mut impl FnMut(Pose, i8),
) -> u64 {
    let dir = seg.direction();
    let d = f64::from(dir);
    let (sin0, cos0) = p0.yaw.sin_cos();
    match seg.steer {
        Steer::Straight => {
            while (k as f64) * step < s_end {
                let ds = d * ((k as f64) * step - s0);
                f(
                    Pose::new(p0.x + ds * cos0, p0.y + ds * sin0, wrap_angle(p0.yaw)),
                    dir,
                );
                k += 1;
            }
        }
        Steer::Left | Steer::Right => {
            let kappa = if seg.steer == Steer::Left { 1.0 } else { -1.0 };
            // Centre of the circle; the car is at centre + κ r (sin θ, −cos θ).
            let cx = p0.x - kappa * r * sin0;
            let cy = p0.y + kappa * r * cos0;
            let (sin_step, cos_step) = (kappa * d * step / r).sin_cos();
            let (mut sn, mut cs) = (0.0, 1.0);
            let mut since_anchor = u32::MAX;
            while (k as f64) * step < s_end {
                let yaw = p0.yaw + kappa * d * ((k as f64) * step - s0) / r;
                if since_anchor >= 32 {
                    (sn, cs) = yaw.sin_cos();
                    since_anchor = 0;
                } else {
                    (sn, cs) = (sn * cos_step + cs * sin_step, cs * cos_step - sn * sin_step);
                }
                since_anchor += 1;
                f(
                    Pose::new(cx + kappa * r * sn, cy - kappa * r * cs, wrap_angle(yaw)),
                    dir,
                );
                k += 1;
            }
        }
    }
    k
}

// ---------------------------------------------------------------------------
// Query normalisation and the candidate search
// ---------------------------------------------------------------------------

/// The goal in the start frame, in turning radii: (x, y, φ) and sin φ, cos φ.
#[derive(Debug, Clone, Copy)]
struct Normalised {
    x: f64,
    y: f64,
    phi: f64,
    sin_phi: f64,
    cos_phi: f64,
}

fn normalise(start: Pose, goal: Pose, radius_m: f64) -> Option<Normalised> {
    let finite = [
        start.x, start.y, start.yaw, goal.x, goal.y, goal.yaw, radius_m,
    ]
    .iter()
    .all(|v| v.is_finite());
    if !finite || radius_m <= 0.0 {
        return None;
    }
    let (s0, c0) = start.yaw.sin_cos();
    let (dx, dy) = (goal.x - start.x, goal.y - start.y);
    let x = (c0 * dx + s0 * dy) / radius_m;
    let y = (c0 * dy - s0 * dx) / radius_m;
    // Also false for NaN (an overflowed dx or dy).
    if !(x.abs() <= MAX_NORMALISED_DISTANCE && y.abs() <= MAX_NORMALISED_DISTANCE) {
        return None;
    }
    // Wrapped first, so that no finite pair of yaws overflows.
    let phi = wrap_angle(wrap_angle(goal.yaw) - wrap_angle(start.yaw));
    let (sin_phi, cos_phi) = phi.sin_cos();
    Some(Normalised {
        x,
        y,
        phi,
        sin_phi,
        cos_phi,
    })
}

/// Which symmetries turn a base (L+ first) solution into the path asked for.
#[derive(Debug, Clone, Copy)]
struct Transform {
    /// Time flip: every length negated.
    flip: bool,
    /// Reflection: left and right exchanged.
    reflect: bool,
    /// Backwards: segments in reverse order.
    reverse: bool,
}

/// A valid solution of one base formula, in radii, before the transform.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    word: &'static [Steer; 5],
    lens: [f64; 5],
    n: u8,
    xf: Transform,
    /// Σ |lens| over the segments longer than `EPS`.
    total: f64,
}

/// Where the candidates go: the shortest one, only its length, or a callback.
trait Sink {
    /// A candidate at least this long (radii) cannot change the result.
    fn bound(&self) -> f64;
    fn offer(&mut self, c: Candidate);
}

struct Best {
    best: Option<Candidate>,
    bound: f64,
}

impl Sink for Best {
    #[inline]
    fn bound(&self) -> f64 {
        self.bound
    }
    #[inline]
    fn offer(&mut self, c: Candidate) {
        if c.total < self.bound {
            self.bound = c.total;
            self.best = Some(c);
        }
    }
}

struct MinLength(f64);

impl Sink for MinLength {
    #[inline]
    fn bound(&self) -> f64 {
        self.0
    }
    #[inline]
    fn offer(&mut self, c: Candidate) {
        if c.total < self.0 {
            self.0 = c.total;
        }
    }
}

struct Each<F: FnMut(RsPath)> {
    f: F,
    radius_m: f64,
}

impl<F: FnMut(RsPath)> Sink for Each<F> {
    fn bound(&self) -> f64 {
        f64::INFINITY
    }
    fn offer(&mut self, c: Candidate) {
        (self.f)(RsPath::from_candidate(&c, self.radius_m));
    }
}

/// |l|, or 0 for a segment short enough to be left out.
#[inline]
fn magnitude(l: f64) -> f64 {
    let a = l.abs();
    if a <= EPS { 0.0 } else { a }
}

/// One transformed copy of the goal, with the two vectors every formula
/// starts from.
#[derive(Debug, Clone, Copy)]
struct Variant {
    phi: f64,
    /// From the centre of the start's left circle, (0, 1), to the centre of
    /// the goal's left circle, (x − sin φ, y + cos φ): used by the words that
    /// end turning the same way as they start (LSL, LRL, LRSL).
    same: Centres,
    /// From (0, 1) to the centre of the goal's right circle,
    /// (x + sin φ, y − cos φ): used by LSR, LRLR, LRSR, LRSLR.
    opposite: Centres,
    xf: Transform,
}

/// A vector between two circle centres in polar form: length ρ and angle θ
/// (θ need not be wrapped; every formula wraps what it derives from it).
#[derive(Debug, Clone, Copy)]
struct Centres {
    rho: f64,
    theta: f64,
}

impl Centres {
    /// The vector (ξ, η).
    #[inline]
    fn new(xi: f64, eta: f64) -> Centres {
        Centres {
            rho: (xi * xi + eta * eta).sqrt(),
            theta: eta.atan2(xi),
        }
    }

    /// The same vector turned by `angle`.
    #[inline]
    fn turned(self, angle: f64) -> Centres {
        Centres {
            rho: self.rho,
            theta: self.theta + angle,
        }
    }

    /// (ξ, η) → (−ξ, η), the time flip: angle π − θ.
    #[inline]
    fn flipped_x(self) -> Centres {
        Centres {
            rho: self.rho,
            theta: PI - self.theta,
        }
    }

    /// (ξ, η) → (ξ, −η): angle −θ.
    #[inline]
    fn flipped_y(self) -> Centres {
        Centres {
            rho: self.rho,
            theta: -self.theta,
        }
    }
}

/// The four sign variants (identity, time flip, reflection, both) of a
/// goal with angle `phi`, given the two vectors of the identity (`same`,
/// `opposite`) and of the reflection (`same_r`, `opposite_r`). The time
/// flip only negates ξ of both vectors and "both" is the time flip of the
/// reflection, so no further square root or atan2 is needed.
#[inline]
fn sign_variants(
    phi: f64,
    same: Centres,
    opposite: Centres,
    same_r: Centres,
    opposite_r: Centres,
    reverse: bool,
) -> [Variant; 4] {
    let xf = |flip, reflect| Transform {
        flip,
        reflect,
        reverse,
    };
    [
        Variant {
            phi,
            same,
            opposite,
            xf: xf(false, false),
        },
        Variant {
            phi: -phi,
            same: same.flipped_x(),
            opposite: opposite.flipped_x(),
            xf: xf(true, false),
        },
        Variant {
            phi: -phi,
            same: same_r,
            opposite: opposite_r,
            xf: xf(false, true),
        },
        Variant {
            phi,
            same: same_r.flipped_x(),
            opposite: opposite_r.flipped_x(),
            xf: xf(true, true),
        },
    ]
}

/// The eight transformed goals of a query: the four sign variants of
/// (x, y, φ) and the four of the backwards goal
/// (x cos φ + y sin φ, x sin φ − y cos φ, φ).
///
/// Only four vectors are computed. Writing C = cos φ, S = sin φ:
/// the identity's vectors are (x − S, y − 1 + C) and (x + S, y − 1 − C);
/// the reflection (x, −y, −φ) has (x + S, −y − 1 + C) and
/// (x − S, −y − 1 − C). The backwards goal joins the same pairs of circles
/// seen from the goal, so its vectors are these four turned by ±φ and
/// mirrored (checked against direct evaluation in the unit tests):
/// same_b = flip_y(turn(−φ) same), opposite_b = turn(φ) opposite_r,
/// same_rb = flip_y(turn(φ) same_r), opposite_rb = turn(−φ) opposite.
#[inline]
fn all_variants(q: &Normalised) -> ([Variant; 4], [Variant; 4]) {
    let (x, y, phi, s, c) = (q.x, q.y, q.phi, q.sin_phi, q.cos_phi);
    let same = Centres::new(x - s, y - 1.0 + c);
    let opposite = Centres::new(x + s, y - 1.0 - c);
    // Reflection: (x, −y, −φ), so sin φ changes sign and cos φ does not.
    let same_r = Centres::new(x + s, -y - 1.0 + c);
    let opposite_r = Centres::new(x - s, -y - 1.0 - c);
    let ahead = sign_variants(phi, same, opposite, same_r, opposite_r, false);
    let backwards = sign_variants(
        phi,
        same.turned(-phi).flipped_y(),
        opposite_r.turned(phi),
        same_r.turned(phi).flipped_y(),
        opposite.turned(-phi),
        true,
    );
    (ahead, backwards)
}

const LSL: [Steer; 5] = {
    use Steer::*;
    [Left, Straight, Left, Straight, Straight]
};
const LSR: [Steer; 5] = {
    use Steer::*;
    [Left, Straight, Right, Straight, Straight]
};
const LRL: [Steer; 5] = {
    use Steer::*;
    [Left, Right, Left, Straight, Straight]
};
const LRLR: [Steer; 5] = {
    use Steer::*;
    [Left, Right, Left, Right, Straight]
};
const LRSL: [Steer; 5] = {
    use Steer::*;
    [Left, Right, Straight, Left, Straight]
};
const LRSR: [Steer; 5] = {
    use Steer::*;
    [Left, Right, Straight, Right, Straight]
};
const LRSLR: [Steer; 5] = {
    use Steer::*;
    [Left, Right, Straight, Left, Right]
};

#[inline]
fn offer3<S: Sink>(sink: &mut S, word: &'static [Steer; 5], t: f64, u: f64, v: f64, xf: Transform) {
    let total = magnitude(t) + magnitude(u) + magnitude(v);
    if total < sink.bound() {
        sink.offer(Candidate {
            word,
            lens: [t, u, v, 0.0, 0.0],
            n: 3,
            xf,
            total,
        });
    }
}

#[inline]
fn offer4<S: Sink>(sink: &mut S, word: &'static [Steer; 5], l: [f64; 4], xf: Transform) {
    let total = magnitude(l[0]) + magnitude(l[1]) + magnitude(l[2]) + magnitude(l[3]);
    if total < sink.bound() {
        sink.offer(Candidate {
            word,
            lens: [l[0], l[1], l[2], l[3], 0.0],
            n: 4,
            xf,
            total,
        });
    }
}

/// [`wrap_angle`] with a fast path for angles in (−3π, 3π], where the sums
/// of a few angles in the formulas land (`rem_euclid` is a division-based
/// `fmod` and was a tenth of the search time); anything else, NaN included,
/// goes through [`wrap_angle`].
#[inline]
fn wrap(a: f64) -> f64 {
    if a > -PI && a <= PI {
        return a;
    }
    let r = if a > PI { a - TAU } else { a + TAU };
    if r > -PI && r <= PI { r } else { wrap_angle(a) }
}

/// True if no candidate whose length (radii) is at least `lower` can beat
/// the sink's bound. The slack covers the segments of up to `EPS` that
/// [`magnitude`] leaves out and the `EPS` of the sign tests, so pruning never
/// drops a candidate that would have won. Every lower bound used is the
/// straight's length plus what the arcs must at least turn: the fixed π/2
/// arcs, and |φ| because the arc lengths add up to at least the net heading
/// change.
#[inline]
fn hopeless<S: Sink>(sink: &S, lower: f64) -> bool {
    lower - 1e-9 >= sink.bound()
}

/// Reeds & Shepp 1990, formula 8.1: L+S+L+. The straight is parallel to the
/// line between the two left-circle centres: u = ρ, t = θ, v = φ − t.
#[inline]
fn lp_sp_lp<S: Sink>(v: &Variant, sink: &mut S) {
    let c = &v.same;
    // The arcs turn by at least |φ|.
    if hopeless(sink, c.rho + v.phi.abs()) {
        return;
    }
    let t = wrap(c.theta);
    let w = wrap(v.phi - t);
    if t >= -EPS && w >= -EPS {
        offer3(sink, &LSL, t, c.rho, w, v.xf);
    }
}

/// Reeds & Shepp 1990, formula 8.2: L+S+R+. An inner tangent between the
/// start's left circle and the goal's right circle, which exists when the
/// centres are at least 2 apart: u = √(ρ² − 4), t = θ + atan2(2, u),
/// v = t − φ.
#[inline]
fn lp_sp_rp<S: Sink>(v: &Variant, sink: &mut S) {
    let c = &v.opposite;
    let rho2 = c.rho * c.rho;
    if rho2 < 4.0 {
        return;
    }
    let u = (rho2 - 4.0).sqrt();
    if hopeless(sink, u + v.phi.abs()) {
        return;
    }
    let t = wrap(c.theta + 2.0_f64.atan2(u));
    let w = wrap(t - v.phi);
    if t >= -EPS && w >= -EPS {
        offer3(sink, &LSR, t, u, w, v.xf);
    }
}

/// Reeds & Shepp 1990, formulas 8.3/8.4: L+R−L (C|C|C, C|CC). The middle
/// circle touches both left circles, so ρ = −4 sin(u/2) with u ≤ 0 and
/// ρ ≤ 4; t = θ + u/2 + π, v = φ − t + u. The last arc may go either way.
/// The printed formula in the paper has a known misprint; this form is
/// derived from the circle geometry (centres (0, 1), (0, 1) + 2(sin t,
/// −cos t), and the goal's left centre 2 further on) and checked by the
/// endpoint tests and against a published corrected implementation.
#[inline]
fn lp_rm_l<S: Sink>(v: &Variant, sink: &mut S) {
    let c = &v.same;
    // |u| = 2 asin(ρ/4) ≥ ρ/2, and the arcs turn by at least |φ|.
    if c.rho > 4.0 || hopeless(sink, (0.5 * c.rho).max(v.phi.abs())) {
        return;
    }
    let u = -2.0 * (0.25 * c.rho).asin();
    let t = wrap(c.theta + 0.5 * u + PI);
    let w = wrap(v.phi - t + u);
    if t >= -EPS {
        offer3(sink, &LRL, t, u, w, v.xf);
    }
}

/// Reeds & Shepp 1990, formula 8.7: L+R+L−R− (CC_u|C_uC). With arcs t, u,
/// −u, v the goal's right centre is at (0, 1) − 2i·e^{i(t−u)}(2 cos u − 1)
/// (complex notation), so cos u = (2 + ρ)/4 for ρ ≤ 2, t = θ + π/2 + u and
/// v = t − 2u − φ. (The other root, 2 cos u − 1 < 0 with u ∈ (π/3, π/2],
/// also reaches the goal but was never shorter than the other candidates in
/// 2·10⁶ random trials, so it is left out, as in the usual formula.)
#[inline]
fn lp_rup_lum_rm<S: Sink>(v: &Variant, sink: &mut S) {
    let c = &v.opposite;
    if c.rho > 2.0 {
        return;
    }
    let u = (0.25 * (2.0 + c.rho)).acos();
    if hopeless(sink, (2.0 * u).max(v.phi.abs())) {
        return;
    }
    let t = wrap(c.theta + FRAC_PI_2 + u);
    let w = wrap(t - 2.0 * u - v.phi);
    if t >= -EPS && w <= EPS {
        offer4(sink, &LRLR, [t, u, -u, w], v.xf);
    }
}

/// Reeds & Shepp 1990, formula 8.8: L+R−L−R+ (C|C_uC_u|C). With arcs t, u,
/// u, v (u ≤ 0) the goal's right centre is at (0, 1) − 2i·e^{it}(2 − e^{−iu}),
/// so ρ² = 20 − 16 cos u, i.e. cos u = (20 − ρ²)/16 ∈ [0, 1] (|u| ≤ π/2),
/// t = θ + π/2 − arg(2 − e^{−iu}) and v = t − φ.
#[inline]
fn lp_rum_lum_rp<S: Sink>(v: &Variant, sink: &mut S) {
    let c = &v.opposite;
    let cos_u = (20.0 - c.rho * c.rho) / 16.0;
    if !(0.0..=1.0).contains(&cos_u) {
        return;
    }
    let u = -cos_u.acos();
    if hopeless(sink, (-2.0 * u).max(v.phi.abs())) {
        return;
    }
    // arg(2 − e^{−iu}) = atan2(sin u, 2 − cos u), and sin u = −√(1 − cos²u).
    let sin_u = -(1.0 - cos_u * cos_u).max(0.0).sqrt();
    let t = wrap(c.theta + FRAC_PI_2 - sin_u.atan2(2.0 - cos_u));
    let w = wrap(t - v.phi);
    if t >= -EPS && w >= -EPS {
        offer4(sink, &LRLR, [t, u, u, w], v.xf);
    }
}

/// Reeds & Shepp 1990, formula 8.9: L+R−π/2 S− L− (C|C_π/2 SC). The goal's
/// left centre is at (0, 1) + e^{it}(−2 + i(u − 2)), so with r = √(ρ² − 4):
/// u = 2 − r (≤ 0 needs ρ ≥ 2√2), t = θ + atan2(r, −2), v = φ − π/2 − t.
#[inline]
fn lp_rm_sm_lm<S: Sink>(v: &Variant, sink: &mut S) {
    let c = &v.same;
    let rho2 = c.rho * c.rho;
    if rho2 < 4.0 {
        return;
    }
    let r = (rho2 - 4.0).sqrt();
    let u = 2.0 - r;
    if u > EPS || hopeless(sink, magnitude(u) + v.phi.abs().max(FRAC_PI_2)) {
        return;
    }
    let t = wrap(c.theta + r.atan2(-2.0));
    let w = wrap(v.phi - FRAC_PI_2 - t);
    if t >= -EPS && w <= EPS {
        offer4(sink, &LRSL, [t, -FRAC_PI_2, u, w], v.xf);
    }
}

/// Reeds & Shepp 1990, formula 8.10: L+R−π/2 S− R− (C|C_π/2 SC). The goal's
/// right centre is at (0, 1) + i(u − 2)e^{it}, so u = 2 − ρ (ρ ≥ 2),
/// t = θ + π/2, v = t + π/2 − φ.
#[inline]
fn lp_rm_sm_rm<S: Sink>(v: &Variant, sink: &mut S) {
    let c = &v.opposite;
    if c.rho < 2.0 {
        return;
    }
    let u = 2.0 - c.rho;
    if hopeless(sink, magnitude(u) + v.phi.abs().max(FRAC_PI_2)) {
        return;
    }
    let t = wrap(c.theta + FRAC_PI_2);
    let w = wrap(t + FRAC_PI_2 - v.phi);
    if t >= -EPS && w <= EPS {
        offer4(sink, &LRSR, [t, -FRAC_PI_2, u, w], v.xf);
    }
}

/// Reeds & Shepp 1990, formula 8.11: L+R−π/2 S− L−π/2 R+
/// (C|C_π/2 SC_π/2|C). The goal's right centre is at
/// (0, 1) + e^{it}(−2 + i(u − 4)), so with r = √(ρ² − 4): u = 4 − r (≤ 0
/// needs ρ ≥ 2√5), t = θ + atan2(r, −2), v = t − φ. The printed formula in
/// the paper has a known misprint; this form is derived from the geometry
/// above and checked by the endpoint tests and against a published
/// corrected implementation.
#[inline]
fn lp_rm_s_lm_rp<S: Sink>(v: &Variant, sink: &mut S) {
    let c = &v.opposite;
    let rho2 = c.rho * c.rho;
    if rho2 < 4.0 {
        return;
    }
    let r = (rho2 - 4.0).sqrt();
    let u = 4.0 - r;
    if u > EPS || hopeless(sink, magnitude(u) + v.phi.abs().max(PI)) {
        return;
    }
    let t = wrap(c.theta + r.atan2(-2.0));
    let w = wrap(t - v.phi);
    if t >= -EPS && w >= -EPS {
        let total = magnitude(t) + PI + magnitude(u) + magnitude(w);
        if total < sink.bound() {
            sink.offer(Candidate {
                word: &LRSLR,
                lens: [t, -FRAC_PI_2, u, -FRAC_PI_2, w],
                n: 5,
                xf: v.xf,
                total,
            });
        }
    }
}

/// Runs every formula under every transform on the normalised goal.
#[inline]
fn search<S: Sink>(q: &Normalised, sink: &mut S) {
    let (ahead, backwards) = all_variants(q);
    // CSC first: it is most often the shortest and tightens the bound.
    for v in &ahead {
        lp_sp_lp(v, sink);
        lp_sp_rp(v, sink);
    }
    for v in &ahead {
        lp_rm_l(v, sink);
        lp_rup_lum_rm(v, sink);
        lp_rum_lum_rp(v, sink);
        lp_rm_sm_lm(v, sink);
        lp_rm_sm_rm(v, sink);
        lp_rm_s_lm_rp(v, sink);
    }
    // Backwards: the goal → start problem, read in reverse order. Only the
    // families that are not their own reverse.
    for v in &backwards {
        lp_rm_l(v, sink);
        lp_rm_sm_lm(v, sink);
        lp_rm_sm_rm(v, sink);
    }
}

/// A left-straight-left path that always exists (angles taken in [0, 2π)).
/// Only a guard against every formula failing its sign tests by rounding,
/// which the tests have not seen happen.
fn fallback(q: &Normalised) -> Candidate {
    let c = Centres::new(q.x - q.sin_phi, q.y - 1.0 + q.cos_phi);
    let t = c.theta.rem_euclid(TAU);
    let w = (q.phi - t).rem_euclid(TAU);
    Candidate {
        word: &LSL,
        lens: [t, c.rho, w, 0.0, 0.0],
        n: 3,
        xf: Transform {
            flip: false,
            reflect: false,
            reverse: false,
        },
        total: magnitude(t) + magnitude(c.rho) + magnitude(w),
    }
}

/// The shortest Reeds-Shepp path from `start` to `goal` (metres, radians)
/// for arcs of `radius_m` metres: the shortest valid candidate of all the
/// formulas (ties go to the first found; no preference for fewer segments).
/// `None` only if an input is not finite, `radius_m <= 0`, or the goal is
/// more than 1e150 radii away. Allocates nothing.
pub fn shortest(start: Pose, goal: Pose, radius_m: f64) -> Option<RsPath> {
    let q = normalise(start, goal, radius_m)?;
    let mut sink = Best {
        best: None,
        bound: f64::INFINITY,
    };
    search(&q, &mut sink);
    let best = sink.best.unwrap_or_else(|| fallback(&q));
    Some(RsPath::from_candidate(&best, radius_m))
}

/// The length in metres of [`shortest`] (equal up to rounding), without
/// building the path. Same `None` cases.
pub fn shortest_length(start: Pose, goal: Pose, radius_m: f64) -> Option<f64> {
    let q = normalise(start, goal, radius_m)?;
    let mut sink = MinLength(f64::INFINITY);
    search(&q, &mut sink);
    let total = if sink.0.is_finite() {
        sink.0
    } else {
        fallback(&q).total
    };
    Some(total * radius_m)
}

/// Calls `f` with every valid candidate: each solution of each formula
/// (8.1–8.11) under each transform that passes its sign tests, 48 words in
/// all (fewer segments where one has zero length). The same path may come
/// more than once. Nothing is called for invalid inputs (see [`shortest`]).
pub fn for_each_candidate(start: Pose, goal: Pose, radius_m: f64, f: impl FnMut(RsPath)) {
    if let Some(q) = normalise(start, goal, radius_m) {
        search(&q, &mut Each { f, radius_m });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn assert_same_vector(a: Centres, b: Centres) {
        assert!((a.rho - b.rho).abs() < 1e-14, "{a:?} {b:?}");
        assert!(wrap_angle(a.theta - b.theta).abs() < 1e-14, "{a:?} {b:?}");
    }

    #[test]
    fn variants_match_transformed_goals() {
        for &(x, y, phi) in &[(1.3, -0.7, 2.1), (-4.0, 0.2, -0.3), (0.1, 3.0, 3.1)] {
            let (s, c) = f64::sin_cos(phi);
            let q = normalise(Pose::default(), Pose::new(x, y, phi), 1.0).unwrap();
            let (ahead, backwards) = all_variants(&q);
            let (xb, yb) = (x * c + y * s, x * s - y * c);
            for (vs, (x, y)) in [(ahead, (x, y)), (backwards, (xb, yb))] {
                let goals = [(x, y, phi), (-x, y, -phi), (x, -y, -phi), (-x, -y, phi)];
                for (v, &(gx, gy, gphi)) in vs.iter().zip(&goals) {
                    assert!((v.phi - gphi).abs() < 1e-15);
                    let (gs, gc) = gphi.sin_cos();
                    assert_same_vector(v.same, Centres::new(gx - gs, gy - 1.0 + gc));
                    assert_same_vector(v.opposite, Centres::new(gx + gs, gy - 1.0 - gc));
                }
            }
        }
    }

    #[test]
    fn fast_wrap_agrees_with_wrap_angle() {
        let mut a = -40.0;
        while a < 40.0 {
            assert!((wrap(a) - wrap_angle(a)).abs() < 1e-15, "{a}");
            assert!(wrap(a) > -PI && wrap(a) <= PI);
            a += 0.0137;
        }
        for a in [PI, -PI, 3.0 * PI, -3.0 * PI, TAU, -TAU, 0.0, 1e300] {
            assert!(wrap(a) > -PI && wrap(a) <= PI, "{a}");
        }
        assert!(wrap(f64::NAN).is_nan());
    }

    #[test]
    fn advance_quarter_circles() {
        let p = advance(Pose::new(0.0, 0.0, 0.0), Steer::Left, FRAC_PI_2 * 2.0, 2.0);
        assert!((p.x - 2.0).abs() < 1e-15 && (p.y - 2.0).abs() < 1e-15);
        assert!((p.yaw - FRAC_PI_2).abs() < 1e-15);
        let p = advance(Pose::new(0.0, 0.0, 0.0), Steer::Right, -FRAC_PI_2, 1.0);
        assert!((p.x + 1.0).abs() < 1e-15 && (p.y + 1.0).abs() < 1e-15);
        assert!((p.yaw - FRAC_PI_2).abs() < 1e-15);
        let p = advance(Pose::new(1.0, 1.0, FRAC_PI_2), Steer::Straight, -3.0, 1.0);
        assert!((p.x - 1.0).abs() < 1e-15 && (p.y + 2.0).abs() < 1e-15);
    }

    #[test]
    fn word_text() {
        let segs = [
            Segment {
                steer: Steer::Left,
                length_m: 1.0,
            },
            Segment {
                steer: Steer::Straight,
                length_m: 2.0,
            },
            Segment {
                steer: Steer::Right,
                length_m: -0.5,
            },
        ];
        let w = Word::from_segments(&segs);
        assert_eq!(w.as_str(), "L+S+R-");
        assert_eq!(w.to_string(), "L+S+R-");
        assert_eq!(w.len(), 3);
        let e = Word::from_segments(&[]);
        assert!(e.is_empty());
        assert_eq!(e.to_string(), "0");
    }

    #[test]
    fn fallback_reaches_goal() {
        let start = Pose::new(0.0, 0.0, 0.0);
        for &(x, y, phi) in &[(1.0, 2.0, 3.0), (-2.0, 0.5, -1.0), (0.0, 0.0, 0.0)] {
            let q = normalise(start, Pose::new(x, y, phi), 1.0).unwrap();
            let p = RsPath::from_candidate(&fallback(&q), 1.0);
            let (e, _) = p.pose_at(start, p.length_m());
            assert!((e.x - x).abs() < 1e-9 && (e.y - y).abs() < 1e-9);
            assert!(wrap_angle(e.yaw - phi).abs() < 1e-9);
        }
    }
}
