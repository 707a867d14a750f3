//! Statistics of a learner's normalised scores over training seeds × evaluation episodes
//! (docs/learners.md, "Statistics"): a percentile-bootstrap 95% interval of the mean that
//! resamples seeds and, within each, episodes; the interquartile mean; and the
//! probability that one learner beats another on the same evaluation episode.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Bootstrap resamples: the interval's ends move by well under 0.005 between reruns with
/// other resampling seeds at this count on a bench's 3 × 100 scores.
pub const RESAMPLES: usize = 2000;
/// The resampling generator's seed (fixed: the same scores give the same interval).
const BOOTSTRAP_SEED: u64 = 0x5eed_b007;

/// What a summary reports of one learner's scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreStats {
    /// Mean over every (seed, episode).
    pub mean: f64,
    /// Percentile-bootstrap 95% interval of `mean`.
    pub ci95: [f64; 2],
    /// Interquartile mean: the mean of the middle half of the pooled scores.
    pub iqm: f64,
}

/// `scores[s][e]`: the score of training seed `s` on evaluation episode `e`.
pub fn score_stats(scores: &[Vec<f64>]) -> ScoreStats {
    let pooled: Vec<f64> = scores.iter().flatten().copied().collect();
    ScoreStats {
        mean: mean(&pooled),
        ci95: bootstrap_ci(scores),
        iqm: interquartile_mean(&pooled),
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// Two-level percentile bootstrap of the mean: each resample draws the seeds with
/// replacement, then within each drawn seed its episodes with replacement, so that the
/// interval carries the spread between training runs and not only between episodes.
pub fn bootstrap_ci(scores: &[Vec<f64>]) -> [f64; 2] {
    let seeds: Vec<&Vec<f64>> = scores.iter().filter(|s| !s.is_empty()).collect();
    if seeds.is_empty() {
        return [f64::NAN, f64::NAN];
    }
    let mut rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED);
    let mut means: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            let (mut sum, mut n) = (0.0, 0usize);
            for _ in 0..seeds.len() {
                let seed = seeds[rng.random_range(0..seeds.len())];
                for _ in 0..seed.len() {
                    sum += seed[rng.random_range(0..seed.len())];
                }
                n += seed.len();
            }
            sum / n as f64
        })
        .collect();
    means.sort_by(f64::total_cmp);
    [quantile(&means, 0.025), quantile(&means, 0.975)]
}

/// The difference of two learners' mean scores, `x − y`, with its percentile-bootstrap 95%
/// interval: each resample draws the evaluation episodes once for both (they are the same
/// episodes), and each learner's training seeds with replacement on their own.
pub fn gap_stats(x: &[Vec<f64>], y: &[Vec<f64>]) -> GapStats {
    let pooled = |s: &[Vec<f64>]| mean(&s.iter().flatten().copied().collect::<Vec<_>>());
    let episodes = x.iter().chain(y).map(Vec::len).min().unwrap_or(0);
    if x.is_empty() || y.is_empty() || episodes == 0 {
        return GapStats {
            mean: f64::NAN,
            ci95: [f64::NAN, f64::NAN],
        };
    }
    let mut rng = ChaCha8Rng::seed_from_u64(BOOTSTRAP_SEED);
    let mut gaps: Vec<f64> = (0..RESAMPLES)
        .map(|_| {
            let drawn: Vec<usize> = (0..episodes).map(|_| rng.random_range(0..episodes)).collect();
            let mut side = |s: &[Vec<f64>]| {
                let mut sum = 0.0;
                for _ in 0..s.len() {
                    let seed = &s[rng.random_range(0..s.len())];
                    sum += drawn.iter().map(|&e| seed[e]).sum::<f64>();
                }
                sum / (s.len() * episodes) as f64
            };
            side(x) - side(y)
        })
        .collect();
    gaps.sort_by(f64::total_cmp);
    GapStats {
        mean: pooled(x) - pooled(y),
        ci95: [quantile(&gaps, 0.025), quantile(&gaps, 0.975)],
    }
}

/// A difference of mean normalised scores and its 95% interval.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct GapStats {
    pub mean: f64,
    pub ci95: [f64; 2],
}

/// The `q` quantile of sorted values, interpolated linearly between order statistics.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let pos = q * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

/// The mean after cutting a quarter of the values (rounded down) off each end.
pub fn interquartile_mean(values: &[f64]) -> f64 {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let cut = v.len() / 4;
    mean(&v[cut..v.len() - cut])
}

/// P(X > Y) + ½ P(X = Y) with X a score of learner `x` and Y one of learner `y` on the
/// *same* evaluation episode (same θ and initial state), over all pairs of their training
/// seeds. Episodes are the columns of `x[s]` and `y[s]`.
pub fn probability_of_improvement(x: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
    let (mut wins, mut pairs) = (0.0, 0usize);
    for xs in x {
        for ys in y {
            for (a, b) in xs.iter().zip(ys) {
                wins += if a > b {
                    1.0
                } else if a == b {
                    0.5
                } else {
                    0.0
                };
                pairs += 1;
            }
        }
    }
    if pairs == 0 {
        f64::NAN
    } else {
        wins / pairs as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_interquartile_mean_ignores_the_outer_quarters() {
        assert_eq!(interquartile_mean(&[100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -100.0]), 3.5);
        assert_eq!(interquartile_mean(&[2.0, 4.0]), 3.0);
    }

    #[test]
    fn the_interval_holds_the_mean_and_widens_with_the_spread_between_seeds() {
        let tight: Vec<Vec<f64>> = (0..3)
            .map(|s| (0..100).map(|e| 0.5 + 0.001 * ((e * 7 + s) % 10) as f64).collect())
            .collect();
        let spread: Vec<Vec<f64>> = (0..3).map(|s| vec![0.2 + 0.3 * s as f64; 100]).collect();
        let [lo, hi] = bootstrap_ci(&tight);
        let m = score_stats(&tight).mean;
        assert!(lo <= m && m <= hi && hi - lo < 0.01, "{lo} {m} {hi}");
        let [lo, hi] = bootstrap_ci(&spread);
        // Seeds at 0.2, 0.5, 0.8: resampled seed sets reach from near 0.2 to near 0.8.
        assert!(lo < 0.35 && hi > 0.65, "{lo} {hi}");
        assert_eq!(
            bootstrap_ci(&spread),
            bootstrap_ci(&spread),
            "same scores, same interval"
        );
    }

    #[test]
    fn improvement_compares_the_same_episode_and_counts_ties_half() {
        let x = vec![vec![1.0, 0.0, 2.0]];
        let y = vec![vec![0.0, 1.0, 2.0], vec![0.5, 0.5, 3.0]];
        // Pairs: (1>0, 0<1, 2=2) and (1>0.5, 0<0.5, 2<3): 2 wins + 1 tie of 6.
        assert!((probability_of_improvement(&x, &y) - 2.5 / 6.0).abs() < 1e-12);
        assert!(probability_of_improvement(&[], &y).is_nan());
    }
}
