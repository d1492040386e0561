//! Elementary functions written so that loops over them vectorise.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4};

/// tan(π/8).
const TAN_PI_8: f64 = 0.414_213_562_373_095_1;

/// Taylor coefficients (−1)ⁿ/(2n+1) of atan(v)/v in v², n = 0..=11.
const ATAN_SERIES: [f64; 12] = {
    let mut c = [0.0; 12];
    let mut n = 0;
    while n < 12 {
        let sign = if n % 2 == 0 { 1.0 } else { -1.0 };
        c[n] = sign / (2 * n + 1) as f64;
        n += 1;
    }
    c
};

/// atan(x) (rad) to within a few ulp, without branches or library calls, so
/// that a loop over it compiles to vector code (libm's atan is a scalar call
/// and was 15 % of the feature time), and with a single division. NaN gives NaN.
///
/// Reduction, carried as a ratio N/D so no step divides: |x| > 1 →
/// π/2 − atan(1/|x|); t > tan(π/8) → π/4 + atan((t−1)/(t+1)); then the
/// half-angle step atan(N/D) = 2·atan(N / (D + √(D² + N²))) leaves
/// |v| ≤ tan(π/16) ≈ 0.199, where 12 terms of the Taylor series leave a
/// truncation error below v²⁵/25 ≈ 1e−19.
#[inline(always)]
pub fn atan(x: f64) -> f64 {
    let ax = x.abs();
    let inverted = ax > 1.0;
    let (n, d) = if inverted { (1.0, ax) } else { (ax, 1.0) };
    let shifted = n > TAN_PI_8 * d;
    let (num, den) = if shifted { (n - d, n + d) } else { (n, d) };
    let v = num / (den + (den * den + num * num).sqrt());
    let w = v * v;
    // Estrin's scheme: the same polynomial as Horner's, in 4 dependent steps
    // instead of 11, since loops over this are bound by latency, not arithmetic.
    let c = &ATAN_SERIES;
    let w2 = w * w;
    let w4 = w2 * w2;
    let w8 = w4 * w4;
    let (q0, q1, q2) = (c[0] + c[1] * w, c[2] + c[3] * w, c[4] + c[5] * w);
    let (q3, q4, q5) = (c[6] + c[7] * w, c[8] + c[9] * w, c[10] + c[11] * w);
    let (r0, r1, r2) = (q0 + q1 * w2, q2 + q3 * w2, q4 + q5 * w2);
    let p = r0 + r1 * w4 + r2 * w8;
    let mut r = 2.0 * v * p;
    if shifted {
        r += FRAC_PI_4;
    }
    if inverted {
        r = FRAC_PI_2 - r;
    }
    // NaN fails both comparisons above and comes through as NaN.
    r.copysign(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn atan_matches_libm_to_a_few_ulp() {
        let mut worst = 0.0f64;
        let mut x = 1e-12;
        while x < 1e12 {
            for v in [x, -x, x * 1.000_37] {
                let (ours, libm) = (atan(v), v.atan());
                worst = worst.max((ours - libm).abs() / libm.abs().max(1e-300));
            }
            x *= 1.001;
        }
        assert!(worst < 8.0 * f64::EPSILON, "worst relative error {worst:e}");
        for v in [0.0, 1.0, TAN_PI_8, -1.0, f64::INFINITY, f64::NEG_INFINITY] {
            assert!((atan(v) - v.atan()).abs() <= 2.0 * f64::EPSILON, "{v}");
        }
        assert!(atan(f64::NAN).is_nan());
    }
}
