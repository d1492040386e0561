//! How sure a figure is: 95 % intervals by a two-way bootstrap over the
//! demonstration sets and the trials of an evaluation.
//!
//! The design is crossed: every set meets every trial (the same poses, the
//! same sensor and robot noise), so a figure is a function of a sets ×
//! trials table of values, some missing (CSR of a trial that failed). Each
//! resample draws the sets with replacement and, independently, the
//! trials with replacement; a cell counts as often as its set and its trial
//! were drawn (the product of the two counts). The interval is the 2.5th
//! and 97.5th percentiles of the statistic over the resamples. Resampling
//! both ways lets the interval carry both sources of doubt: which
//! demonstrations the method happened to learn from, and which places it
//! happened to be asked to drive.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Resamples per interval.
pub const RESAMPLES: usize = 2000;

/// A statistic with its 95 % interval (`None` where too few resamples
/// have a value: fewer than half).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    pub estimate: f64,
    pub low: Option<f64>,
    pub high: Option<f64>,
}

/// A sets × trials table of values, `None` where the metric does not apply.
#[derive(Debug, Clone)]
pub struct Table {
    pub sets: usize,
    pub trials: usize,
    /// Row-major: set, then trial.
    pub values: Vec<Option<f64>>,
}

impl Table {
    pub fn new(sets: usize, trials: usize, values: Vec<Option<f64>>) -> Self {
        assert_eq!(values.len(), sets * trials, "a value per set and trial");
        Self {
            sets,
            trials,
            values,
        }
    }

    /// Cells with a value.
    pub fn count(&self) -> usize {
        self.values.iter().flatten().count()
    }
}

/// How to reduce weighted cells to one figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Statistic {
    /// The mean of the values present.
    Mean,
    /// Of two tables: the mean of `a − b` over the cells where both are
    /// present (SR's difference in points).
    Difference,
    /// Of two tables: 100 · (Σ a / Σ b − 1) over the cells where both are
    /// present (CSR, TL, MHD: how many per cent `a` is above `b`, paired).
    PercentDifference,
}

impl Statistic {
    /// The statistic of `a` (and `b`) with each cell weighted by its set's
    /// and its trial's counts; `None` where no present cell has weight.
    fn of(self, a: &Table, b: Option<&Table>, set_w: &[u32], trial_w: &[u32]) -> Option<f64> {
        let (mut sa, mut sb, mut w) = (0.0, 0.0, 0.0);
        for (s, &ws) in set_w.iter().enumerate() {
            if ws == 0 {
                continue;
            }
            for (t, &wt) in trial_w.iter().enumerate() {
                if wt == 0 {
                    continue;
                }
                let i = s * a.trials + t;
                let weight = f64::from(ws * wt);
                match (a.values[i], b.map(|b| b.values[i])) {
                    (Some(x), None) if self == Self::Mean => {
                        sa += weight * x;
                        w += weight;
                    }
                    (Some(x), Some(Some(y))) => {
                        sa += weight * x;
                        sb += weight * y;
                        w += weight;
                    }
                    _ => {}
                }
            }
        }
        if w == 0.0 {
            return None;
        }
        match self {
            Self::Mean => Some(sa / w),
            Self::Difference => Some((sa - sb) / w),
            Self::PercentDifference => (sb > 0.0).then(|| 100.0 * (sa / sb - 1.0)),
        }
    }
}

/// The statistic of `a` (and, for a difference, `b`, of the same shape)
/// with its bootstrap interval; `seed` makes the resamples, so one table
/// and one seed give one interval. `None` where no cell has a value.
pub fn bootstrap(
    a: &Table,
    b: Option<&Table>,
    statistic: Statistic,
    seed: u64,
) -> Option<Interval> {
    if let Some(b) = b {
        assert_eq!((a.sets, a.trials), (b.sets, b.trials), "paired tables");
    }
    if statistic == Statistic::Mean {
        assert!(b.is_none(), "a mean is of one table");
    }
    let ones_s = vec![1u32; a.sets];
    let ones_t = vec![1u32; a.trials];
    let estimate = statistic.of(a, b, &ones_s, &ones_t)?;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut set_w, mut trial_w) = (vec![0u32; a.sets], vec![0u32; a.trials]);
    let mut draws = Vec::with_capacity(RESAMPLES);
    for _ in 0..RESAMPLES {
        set_w.fill(0);
        trial_w.fill(0);
        for _ in 0..a.sets {
            set_w[rng.random_range(0..a.sets)] += 1;
        }
        for _ in 0..a.trials {
            trial_w[rng.random_range(0..a.trials)] += 1;
        }
        if let Some(v) = statistic.of(a, b, &set_w, &trial_w) {
            draws.push(v);
        }
    }
    let (low, high) = if draws.len() * 2 >= RESAMPLES {
        draws.sort_by(f64::total_cmp);
        let at = |q: f64| draws[((draws.len() - 1) as f64 * q).round() as usize];
        (Some(at(0.025)), Some(at(0.975)))
    } else {
        (None, None)
    };
    Some(Interval {
        estimate,
        low,
        high,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn table(sets: usize, trials: usize, f: impl Fn(usize, usize) -> Option<f64>) -> Table {
        let values = (0..sets)
            .flat_map(|s| (0..trials).map(move |t| (s, t)))
            .map(|(s, t)| f(s, t))
            .collect();
        Table::new(sets, trials, values)
    }

    #[test]
    fn the_estimate_is_the_statistic_of_the_whole_table() {
        let a = table(2, 3, |s, t| (t != 1).then_some((s * 3 + t) as f64));
        // Present: 0, 2, 3, 5.
        let m = bootstrap(&a, None, Statistic::Mean, 1).unwrap();
        assert_eq!(m.estimate, 2.5);
        let b = table(2, 3, |_, t| (t != 2).then_some(1.0));
        // Both present at (0,0), (1,0): a = 0, 3; b = 1, 1.
        let d = bootstrap(&a, Some(&b), Statistic::Difference, 1).unwrap();
        assert_eq!(d.estimate, 0.5);
        let p = bootstrap(&a, Some(&b), Statistic::PercentDifference, 1).unwrap();
        assert_eq!(p.estimate, 50.0);
        let none = table(2, 3, |_, _| None);
        assert!(bootstrap(&none, None, Statistic::Mean, 1).is_none());
    }

    #[test]
    fn the_interval_holds_the_estimate_and_narrows_with_more_data() {
        // Noise that differs per set and per trial, deterministic.
        let noisy = |sets, trials| {
            table(sets, trials, |s, t| {
                let h = super::super::mix_seed(7, "noise", s * 1000 + t);
                Some(10.0 + (h % 1000) as f64 / 100.0)
            })
        };
        let width = |t: &Table| {
            let i = bootstrap(t, None, Statistic::Mean, 3).unwrap();
            let (l, h) = (i.low.unwrap(), i.high.unwrap());
            assert!(l <= i.estimate && i.estimate <= h, "{i:?}");
            h - l
        };
        let small = width(&noisy(2, 10));
        let large = width(&noisy(8, 80));
        assert!(large < small / 2.0, "{large} against {small}");
        // One seed, one interval.
        let t = noisy(3, 10);
        assert_eq!(
            bootstrap(&t, None, Statistic::Mean, 5),
            bootstrap(&t, None, Statistic::Mean, 5)
        );
    }

    #[test]
    fn a_paired_difference_sees_what_the_spread_of_either_hides() {
        // b varies a lot from trial to trial; a is b plus 5 %: the paired
        // interval is tight around 5 % and excludes 0.
        let b = table(3, 30, |s, t| Some(1.0 + (t % 7) as f64 + 0.1 * s as f64));
        let a = table(3, 30, |s, t| b.values[s * 30 + t].map(|v| v * 1.05));
        let p = bootstrap(&a, Some(&b), Statistic::PercentDifference, 9).unwrap();
        assert!((p.estimate - 5.0).abs() < 1e-9, "{p:?}");
        assert!(p.low.unwrap() > 4.9 && p.high.unwrap() < 5.1, "{p:?}");
        let ma = bootstrap(&a, None, Statistic::Mean, 9).unwrap();
        let mb = bootstrap(&b, None, Statistic::Mean, 9).unwrap();
        assert!(
            ma.low.unwrap() < mb.high.unwrap(),
            "the unpaired intervals overlap"
        );
    }

    #[test]
    fn too_few_values_give_no_interval() {
        // One value among 1000 cells: about 59 % of resamples miss it
        // (set 0 drawn: 65 %; trial 0 drawn: 63 %).
        let a = table(10, 100, |s, t| (s == 0 && t == 0).then_some(1.0));
        let i = bootstrap(&a, None, Statistic::Mean, 1).unwrap();
        assert_eq!(i.estimate, 1.0);
        assert_eq!((i.low, i.high), (None, None));
    }
}
