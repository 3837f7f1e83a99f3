//! Feature statistics as LeRobot computes them (`compute_stats.py` of lerobot 0.4 /
//! lerobot-dataset 0.4.4): per episode `get_feature_stats(axis=0)` (min, max, mean, population
//! std, count and the 1/10/50/90/99 % quantiles read off a 5000-bin histogram spanning the
//! episode's range), and over episodes `aggregate_stats` (count-weighted means, the parallel
//! variance formula, count-weighted quantiles).
//!
//! One difference on purpose: LeRobot accumulates float32 features in float32 (`np.mean` of a
//! float32 array, then `E[x^2] - E[x]^2`), this code in double precision with two passes, so the
//! two agree to float32 rounding (the standard deviation to the rounding of that difference).

use serde_json::Value as J;

/// The quantile levels LeRobot stores (`DEFAULT_QUANTILES`).
pub const QUANTILES: [f64; 5] = [0.01, 0.10, 0.50, 0.90, 0.99];
/// Their keys in `stats.json` and the episode metadata (`q01`..`q99`).
pub const QUANTILE_KEYS: [&str; 5] = ["q01", "q10", "q50", "q90", "q99"];
/// Histogram bins per dimension (`RunningQuantileStats(num_quantile_bins=5000)`).
const BINS: usize = 5000;
/// How far the histogram's outer edges lie beyond the data (`min - 1e-10`, `max + 1e-10`).
const EDGE_PAD: f64 = 1e-10;

/// Statistics of one feature: one value per dimension, plus the frame count.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureStats {
    /// Smallest value per dimension.
    pub min: Vec<f64>,
    /// Largest value per dimension.
    pub max: Vec<f64>,
    /// Mean per dimension.
    pub mean: Vec<f64>,
    /// Population standard deviation per dimension.
    pub std: Vec<f64>,
    /// Frames.
    pub count: u64,
    /// Quantiles at [`QUANTILES`], each one value per dimension.
    pub quantiles: [Vec<f64>; 5],
}

impl FeatureStats {
    /// Statistics of a row-major `rows x width` matrix (one row per frame), as LeRobot's
    /// `get_feature_stats(array, axis=0)`: with fewer than two rows every quantile is the mean.
    /// `scratch` is reused between calls (the histogram of one dimension).
    pub fn compute(values: &[f64], width: usize, scratch: &mut Vec<u32>) -> FeatureStats {
        let rows = values.len().checked_div(width).unwrap_or(0);
        let mut s = FeatureStats {
            min: vec![f64::NAN; width],
            max: vec![f64::NAN; width],
            mean: vec![f64::NAN; width],
            std: vec![f64::NAN; width],
            count: rows as u64,
            quantiles: std::array::from_fn(|_| vec![f64::NAN; width]),
        };
        if rows == 0 {
            return s;
        }
        let n = rows as f64;
        for j in 0..width {
            let col = || (0..rows).map(|r| values[r * width + j]);
            let (mut lo, mut hi, mut sum) = (f64::INFINITY, f64::NEG_INFINITY, 0.0);
            let mut nan = false;
            for x in col() {
                nan |= x.is_nan();
                lo = lo.min(x);
                hi = hi.max(x);
                sum += x;
            }
            if nan {
                // NumPy propagates NaN through min, max, mean and std alike.
                continue;
            }
            let mean = sum / n;
            let var = col().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
            s.min[j] = lo;
            s.max[j] = hi;
            s.mean[j] = mean;
            s.std[j] = var.max(0.0).sqrt();
            if rows < 2 {
                for q in &mut s.quantiles {
                    q[j] = mean;
                }
                continue;
            }
            let edges = Edges::new(lo - EDGE_PAD, hi + EDGE_PAD);
            scratch.clear();
            scratch.resize(BINS, 0);
            for x in col() {
                scratch[edges.bin(x)] += 1;
            }
            let mut cum = 0u64;
            let mut k = 0usize;
            for (qi, &level) in QUANTILES.iter().enumerate() {
                let target = level * n;
                // np.searchsorted(cumsum, target): the first bin whose cumulative count reaches it.
                while k < BINS && ((cum + u64::from(scratch[k])) as f64) < target {
                    cum += u64::from(scratch[k]);
                    k += 1;
                }
                s.quantiles[qi][j] = if k == 0 {
                    edges.at(0)
                } else if k >= BINS {
                    edges.at(BINS)
                } else {
                    let in_bin = f64::from(scratch[k]);
                    if in_bin == 0.0 {
                        edges.at(k)
                    } else {
                        let fraction = (target - cum as f64) / in_bin;
                        edges.at(k) + fraction * (edges.at(k + 1) - edges.at(k))
                    }
                };
            }
        }
        s
    }

    /// Combines per-episode statistics as LeRobot's `aggregate_stats` does; None for no parts.
    pub fn aggregate<'a>(
        parts: impl IntoIterator<Item = &'a FeatureStats>,
    ) -> Option<FeatureStats> {
        let parts: Vec<&FeatureStats> = parts.into_iter().collect();
        let first = parts.first()?;
        let width = first.mean.len();
        let total: u64 = parts.iter().map(|p| p.count).sum();
        let t = total.max(1) as f64;
        let weighted = |pick: &dyn Fn(&FeatureStats) -> &Vec<f64>| -> Vec<f64> {
            (0..width)
                .map(|j| {
                    parts
                        .iter()
                        .map(|p| pick(p).get(j).copied().unwrap_or(f64::NAN) * p.count as f64)
                        .sum::<f64>()
                        / t
                })
                .collect()
        };
        let mean = weighted(&|p| &p.mean);
        let std = (0..width)
            .map(|j| {
                let var = parts
                    .iter()
                    .map(|p| {
                        let (m, s) = (p.mean.get(j), p.std.get(j));
                        let (m, s) = (
                            m.copied().unwrap_or(f64::NAN),
                            s.copied().unwrap_or(f64::NAN),
                        );
                        (s * s + (m - mean[j]) * (m - mean[j])) * p.count as f64
                    })
                    .sum::<f64>()
                    / t;
                var.sqrt()
            })
            .collect();
        let fold = |pick: &dyn Fn(&FeatureStats) -> &Vec<f64>, f: fn(f64, f64) -> f64| {
            (0..width)
                .map(|j| {
                    parts
                        .iter()
                        .map(|p| pick(p).get(j).copied().unwrap_or(f64::NAN))
                        .reduce(|a, b| {
                            if a.is_nan() || b.is_nan() {
                                f64::NAN
                            } else {
                                f(a, b)
                            }
                        })
                        .unwrap_or(f64::NAN)
                })
                .collect()
        };
        Some(FeatureStats {
            min: fold(&|p| &p.min, f64::min),
            max: fold(&|p| &p.max, f64::max),
            mean,
            std,
            count: total,
            quantiles: std::array::from_fn(|i| weighted(&|p| &p.quantiles[i])),
        })
    }

    /// The `stats.json` object: `min max mean std count q01 q10 q50 q90 q99`. For integer
    /// features min and max are integers, as LeRobot writes them. Non-finite values become null.
    pub fn to_json(&self, integer: bool) -> J {
        let mut m = serde_json::Map::new();
        let ints = |v: &[f64]| J::Array(v.iter().map(|&x| int_json(x)).collect());
        if integer {
            m.insert("min".into(), ints(&self.min));
            m.insert("max".into(), ints(&self.max));
        } else {
            m.insert("min".into(), floats_json(&self.min));
            m.insert("max".into(), floats_json(&self.max));
        }
        m.insert("mean".into(), floats_json(&self.mean));
        m.insert("std".into(), floats_json(&self.std));
        m.insert("count".into(), J::Array(vec![J::from(self.count)]));
        for (k, q) in QUANTILE_KEYS.iter().zip(&self.quantiles) {
            m.insert((*k).into(), floats_json(q));
        }
        J::Object(m)
    }
}

fn floats_json(v: &[f64]) -> J {
    J::Array(
        v.iter()
            .map(|&x| serde_json::Number::from_f64(x).map_or(J::Null, J::Number))
            .collect(),
    )
}

fn int_json(x: f64) -> J {
    if x.is_finite() && x.abs() < 9.0e15 {
        J::from(x as i64)
    } else {
        J::Null
    }
}

/// `np.linspace(lo, hi, BINS + 1)`: `lo + i * step`, the last edge exactly `hi`.
struct Edges {
    lo: f64,
    hi: f64,
    step: f64,
}

impl Edges {
    fn new(lo: f64, hi: f64) -> Edges {
        Edges {
            lo,
            hi,
            step: (hi - lo) / BINS as f64,
        }
    }

    fn at(&self, i: usize) -> f64 {
        if i >= BINS {
            self.hi
        } else {
            self.lo + i as f64 * self.step
        }
    }

    /// The bin of `x` as `np.histogram` counts it: `edges[i] <= x < edges[i + 1]`, the last bin
    /// closed on the right.
    fn bin(&self, x: f64) -> usize {
        let guess = if self.step > 0.0 {
            ((x - self.lo) / self.step).floor()
        } else {
            0.0
        };
        let mut i = if guess.is_nan() || guess < 0.0 {
            0
        } else {
            (guess as usize).min(BINS - 1)
        };
        while i > 0 && x < self.at(i) {
            i -= 1;
        }
        while i + 1 < BINS && x >= self.at(i + 1) {
            i += 1;
        }
        i
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Straight from the definitions (sort-free): the histogram quantile of LeRobot for a small
    /// sample, worked by hand. Values 0, 1, 2, 3 (n = 4): edges from -1e-10 to 3 + 1e-10; q50
    /// targets a count of 2, reached in the bin holding 1.0, so it is that bin's left edge plus
    /// the whole bin width (fraction (2 - 1) / 1).
    #[test]
    fn quantiles_follow_the_histogram_rule() {
        let v = [0.0, 1.0, 2.0, 3.0];
        let s = FeatureStats::compute(&v, 1, &mut Vec::new());
        let lo = -EDGE_PAD;
        let step = (3.0 + 2.0 * EDGE_PAD) / BINS as f64;
        let bin_of_1 = ((1.0 - lo) / step).floor();
        let expected_q50 = lo + (bin_of_1 + 1.0) * step;
        assert!((s.quantiles[2][0] - expected_q50).abs() < 1e-12);
        // q01 targets 0.04 frames: the first bin already holds one, so it is the left edge.
        assert_eq!(s.quantiles[0][0], lo);
        assert_eq!((s.min[0], s.max[0], s.mean[0]), (0.0, 3.0, 1.5));
        assert!((s.std[0] - 1.25f64.sqrt()).abs() < 1e-15);
        assert_eq!(s.count, 4);
    }

    #[test]
    fn one_frame_gives_the_mean_for_every_quantile() {
        let s = FeatureStats::compute(&[2.0, -1.0], 2, &mut Vec::new());
        assert_eq!(s.count, 1);
        for q in &s.quantiles {
            assert_eq!(q, &vec![2.0, -1.0]);
        }
        assert_eq!(s.std, vec![0.0, 0.0]);
    }

    /// Aggregating the stats of two halves gives the stats of the whole (mean, std, min, max
    /// exactly; quantiles are count-weighted means by LeRobot's definition).
    #[test]
    fn aggregate_matches_the_whole() {
        let a: Vec<f64> = (0..50).map(|i| (i as f64 * 0.37).sin()).collect();
        let b: Vec<f64> = (0..30).map(|i| 2.0 + (i as f64 * 0.11).cos()).collect();
        let mut scratch = Vec::new();
        let sa = FeatureStats::compute(&a, 1, &mut scratch);
        let sb = FeatureStats::compute(&b, 1, &mut scratch);
        let all: Vec<f64> = a.iter().chain(&b).copied().collect();
        let whole = FeatureStats::compute(&all, 1, &mut scratch);
        let agg = FeatureStats::aggregate([&sa, &sb]).unwrap();
        assert_eq!(agg.count, 80);
        assert!((agg.mean[0] - whole.mean[0]).abs() < 1e-14);
        assert!((agg.std[0] - whole.std[0]).abs() < 1e-14);
        assert_eq!((agg.min[0], agg.max[0]), (whole.min[0], whole.max[0]));
        let q = (sa.quantiles[2][0] * 50.0 + sb.quantiles[2][0] * 30.0) / 80.0;
        assert!((agg.quantiles[2][0] - q).abs() < 1e-15);
    }

    #[test]
    fn bins_close_on_the_right_only_at_the_end() {
        let e = Edges::new(0.0, 1.0);
        assert_eq!(e.bin(0.0), 0);
        assert_eq!(e.bin(1.0), BINS - 1);
        assert_eq!(e.bin(e.at(7)), 7);
        assert_eq!(e.bin(f64::from_bits(e.at(7).to_bits() - 1)), 6);
    }
}
