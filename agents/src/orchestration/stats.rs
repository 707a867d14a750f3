//! Statistics of a learner's normalised scores over training seeds × evaluation episodes
//! (docs/learners.md, "Statistics").
//!
//! Every seed of a bench is scored on the *same* evaluation episodes, so the scores form a
//! crossed design: `y[s][e] = μ + a_s + b_e + c_se`, a seed effect, an episode effect shared
//! by every seed, and their interaction. The mean over S seeds and E episodes then has the
//! variance σ_a²/S + σ_b²/E + σ_c²/(SE). Resampling episodes within each seed (as a
//! two-level bootstrap does) treats the shared b_e as S independent draws and understates
//! the episode term S-fold; a percentile bootstrap over 3 seeds also has only 10 distinct
//! seed sets. The interval here estimates the three variance components from the two-way
//! ANOVA mean squares and takes a Student t quantile with Satterthwaite's degrees of
//! freedom; `tests::coverage_*` measures how often it covers the true mean.

use serde::{Deserialize, Serialize};

/// What a summary reports of one learner's scores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ScoreStats {
    /// Mean over every (seed, episode).
    pub mean: f64,
    /// 95% interval of `mean` for the crossed design (see [`crossed_interval`]).
    pub ci95: [f64; 2],
    /// Interquartile mean: the mean of the middle half of the pooled scores.
    pub iqm: f64,
}

/// `scores[s][e]`: the score of training seed `s` on evaluation episode `e`.
pub fn score_stats(scores: &[Vec<f64>]) -> ScoreStats {
    let pooled: Vec<f64> = scores.iter().flatten().copied().collect();
    ScoreStats {
        mean: mean(&pooled),
        ci95: crossed_interval(scores),
        iqm: interquartile_mean(&pooled),
    }
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len().max(1) as f64
}

/// A variance estimate as a sum of mean squares `coefficient × ms` with their degrees of
/// freedom, for Satterthwaite's approximation.
#[derive(Default)]
struct VarianceSum {
    terms: Vec<(f64, f64, f64)>,
}

impl VarianceSum {
    fn add(&mut self, coefficient: f64, ms: f64, df: f64) {
        if coefficient != 0.0 && df > 0.0 {
            self.terms.push((coefficient, ms, df));
        }
    }
    fn value(&self) -> f64 {
        self.terms.iter().map(|(c, m, _)| c * m).sum()
    }
    /// (Σ cᵢ mᵢ)² / Σ (cᵢ mᵢ)² / dfᵢ.
    fn df(&self) -> f64 {
        let den: f64 = self.terms.iter().map(|(c, m, df)| (c * m).powi(2) / df).sum();
        if den > 0.0 {
            self.value().powi(2) / den
        } else {
            f64::INFINITY
        }
    }
    /// `centre ± t(0.975, df) · √value`.
    fn interval(&self, centre: f64) -> [f64; 2] {
        let v = self.value().max(0.0);
        if self.terms.is_empty() || !v.is_finite() {
            return [f64::NAN, f64::NAN];
        }
        let half = student_t_quantile(0.975, self.df()) * v.sqrt();
        [centre - half, centre + half]
    }
}

/// The two-way ANOVA of one learner's `[seed][episode]` scores (one score per cell).
struct Anova {
    seeds: usize,
    episodes: usize,
    grand: f64,
    /// Mean squares of seeds, episodes and the residual (interaction).
    ms_seed: f64,
    ms_episode: f64,
    ms_residual: f64,
    /// The per-episode means over seeds.
    episode_means: Vec<f64>,
}

impl Anova {
    /// `None` unless every seed has the same number of episodes and there are at least
    /// two of each.
    fn of(scores: &[Vec<f64>]) -> Option<Anova> {
        let (s, e) = (scores.len(), scores.first().map_or(0, Vec::len));
        if s < 2 || e < 2 || scores.iter().any(|row| row.len() != e) {
            return None;
        }
        let grand = scores.iter().flatten().sum::<f64>() / (s * e) as f64;
        let seed_means: Vec<f64> = scores.iter().map(|r| mean(r)).collect();
        let episode_means: Vec<f64> = (0..e)
            .map(|j| scores.iter().map(|r| r[j]).sum::<f64>() / s as f64)
            .collect();
        let ss = |v: &[f64]| v.iter().map(|m| (m - grand).powi(2)).sum::<f64>();
        let mut residual = 0.0;
        for (row, rm) in scores.iter().zip(&seed_means) {
            for (y, cm) in row.iter().zip(&episode_means) {
                residual += (y - rm - cm + grand).powi(2);
            }
        }
        Some(Anova {
            seeds: s,
            episodes: e,
            grand,
            ms_seed: e as f64 * ss(&seed_means) / (s - 1) as f64,
            ms_episode: s as f64 * ss(&episode_means) / (e - 1) as f64,
            ms_residual: residual / ((s - 1) * (e - 1)) as f64,
            episode_means,
        })
    }

    /// The variance of the grand mean, σ_a²/S + σ_b²/E + σ_c²/(SE), from the components
    /// the mean squares estimate (σ_c² = MS_res, σ_a² = (MS_seed − MS_res)/E, σ_b² =
    /// (MS_ep − MS_res)/S, each at least 0).
    fn variance_of_mean(&self) -> VarianceSum {
        let se = (self.seeds * self.episodes) as f64;
        let (df_s, df_e) = ((self.seeds - 1) as f64, (self.episodes - 1) as f64);
        let df_r = df_s * df_e;
        let mut v = VarianceSum::default();
        let seed_part = self.ms_seed > self.ms_residual;
        let episode_part = self.ms_episode > self.ms_residual;
        match (seed_part, episode_part) {
            (true, true) => {
                v.add(1.0 / se, self.ms_seed, df_s);
                v.add(1.0 / se, self.ms_episode, df_e);
                v.add(-1.0 / se, self.ms_residual, df_r);
            }
            (true, false) => v.add(1.0 / se, self.ms_seed, df_s),
            (false, true) => v.add(1.0 / se, self.ms_episode, df_e),
            (false, false) => v.add(1.0 / se, self.ms_residual, df_r),
        }
        v
    }
}

/// The 95% interval of the mean of `scores[seed][episode]`, all seeds scored on the same
/// episodes: mean ± t · √V̂ with V̂ the crossed design's variance of the mean estimated from
/// the two-way ANOVA, and t Student's with Satterthwaite's degrees of freedom. One seed:
/// the interval over its episodes alone (it cannot see the spread between training runs,
/// and a summary says so); episodes of unequal count: a t interval over the seeds' means.
pub fn crossed_interval(scores: &[Vec<f64>]) -> [f64; 2] {
    let rows: Vec<&Vec<f64>> = scores.iter().filter(|s| !s.is_empty()).collect();
    let pooled: Vec<f64> = rows.iter().copied().flatten().copied().collect();
    let centre = mean(&pooled);
    if rows.is_empty() {
        return [f64::NAN, f64::NAN];
    }
    let rows: Vec<Vec<f64>> = rows.into_iter().cloned().collect();
    if let Some(anova) = Anova::of(&rows) {
        return anova.variance_of_mean().interval(anova.grand);
    }
    let one_sample = |v: &[f64]| {
        let n = v.len();
        let mut sum = VarianceSum::default();
        if n >= 2 {
            let m = mean(v);
            let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1) as f64;
            sum.add(1.0 / n as f64, var, (n - 1) as f64);
        }
        sum
    };
    if rows.len() == 1 {
        return one_sample(&rows[0]).interval(centre);
    }
    let seed_means: Vec<f64> = rows.iter().map(|r| mean(r)).collect();
    one_sample(&seed_means).interval(mean(&seed_means))
}

/// The difference of two learners' mean scores, `x − y`, with its 95% interval. Both are
/// scored on the same episodes, and their seeds are independent training runs: the
/// variance of the difference is each learner's seed and interaction terms plus the
/// variance over episodes of the difference of their episode effects, estimated from the
/// per-episode differences of the two learners' episode means (which also carry the
/// interaction terms once, hence the correction).
pub fn gap_stats(x: &[Vec<f64>], y: &[Vec<f64>]) -> GapStats {
    let nan = GapStats {
        mean: f64::NAN,
        ci95: [f64::NAN, f64::NAN],
    };
    let pooled = |s: &[Vec<f64>]| mean(&s.iter().flatten().copied().collect::<Vec<_>>());
    if x.is_empty() || y.is_empty() {
        return nan;
    }
    let gap = pooled(x) - pooled(y);
    let (Some(ax), Some(ay)) = (Anova::of(x), Anova::of(y)) else {
        // One seed on a side, or ragged rows: the per-episode differences of the means alone.
        let e = x.iter().chain(y).map(Vec::len).min().unwrap_or(0);
        if e < 2 {
            return GapStats { mean: gap, ..nan };
        }
        let col = |s: &[Vec<f64>], j: usize| s.iter().map(|r| r[j]).sum::<f64>() / s.len() as f64;
        let d: Vec<f64> = (0..e).map(|j| col(x, j) - col(y, j)).collect();
        return GapStats {
            mean: gap,
            ci95: crossed_interval(&[d]),
        };
    };
    if ax.episodes != ay.episodes {
        return GapStats { mean: gap, ..nan };
    }
    let e = ax.episodes as f64;
    let d: Vec<f64> = ax
        .episode_means
        .iter()
        .zip(&ay.episode_means)
        .map(|(a, b)| a - b)
        .collect();
    let dm = mean(&d);
    let var_d = d.iter().map(|v| (v - dm).powi(2)).sum::<f64>() / (e - 1.0);
    let mut v = VarianceSum::default();
    for a in [&ax, &ay] {
        let se = (a.seeds as f64) * e;
        let (df_s, df_r) = ((a.seeds - 1) as f64, (a.seeds - 1) as f64 * (e - 1.0));
        // σ_a²/S + σ_c²/(SE) = MS_seed/(SE); the interaction's σ_c²/(SE) is also in
        // var_d/E and is taken out once.
        if a.ms_seed > a.ms_residual {
            v.add(1.0 / se, a.ms_seed, df_s);
            v.add(-1.0 / se, a.ms_residual, df_r);
        }
    }
    v.add(1.0 / e, var_d, e - 1.0);
    if v.value() <= 0.0 {
        v = VarianceSum::default();
        v.add(1.0 / e, var_d, e - 1.0);
    }
    GapStats {
        mean: gap,
        ci95: v.interval(gap),
    }
}

/// A difference of mean normalised scores and its 95% interval.
#[derive(Debug, Clone, Copy, serde::Serialize)]
pub struct GapStats {
    pub mean: f64,
    pub ci95: [f64; 2],
}

/// The spread between a learner's training runs: the standard deviation of its seeds'
/// mean scores, and the seed whose mean is lowest.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SeedSpread {
    pub seed_sd: f64,
    pub worst_seed: WorstSeed,
}

/// The training seed with the lowest mean normalised score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct WorstSeed {
    pub seed: u64,
    pub normalized: f64,
}

/// `seed_means`: (training seed, its mean normalised score); `None` when empty.
pub fn seed_spread(seed_means: &[(u64, f64)]) -> Option<SeedSpread> {
    let worst = seed_means.iter().copied().min_by(|a, b| a.1.total_cmp(&b.1))?;
    let values: Vec<f64> = seed_means.iter().map(|s| s.1).collect();
    let m = mean(&values);
    let seed_sd = if values.len() < 2 {
        0.0
    } else {
        (values.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (values.len() - 1) as f64).sqrt()
    };
    Some(SeedSpread {
        seed_sd,
        worst_seed: WorstSeed {
            seed: worst.0,
            normalized: worst.1,
        },
    })
}

/// Below this many training seeds a summary says that its intervals rest on few runs.
pub const FEW_SEEDS: u64 = 5;

/// The line a summary carries when its intervals rest on fewer than [`FEW_SEEDS`] seeds.
pub fn few_seeds_caution(seeds: u64) -> Option<String> {
    (seeds < FEW_SEEDS).then(|| {
        format!(
            "the intervals rest on {seeds} training seed{} (fewer than {FEW_SEEDS}): the spread between training runs is poorly known, so read them as rough",
            if seeds == 1 { "" } else { "s" }
        )
    })
}

/// The `p` quantile of Student's t with `df` degrees of freedom (`df` may be fractional,
/// as Satterthwaite's are; infinite gives the normal's).
pub fn student_t_quantile(p: f64, mut df: f64) -> f64 {
    if !(0.0..1.0).contains(&p) || p == 0.0 || df.is_nan() || df <= 0.0 {
        return f64::NAN;
    }
    if p < 0.5 {
        return -student_t_quantile(1.0 - p, df);
    }
    if p == 0.5 {
        return 0.0;
    }
    if df.is_infinite() || df > 1e7 {
        df = 1e7;
    }
    // Bisection on the CDF: monotone, and 200 halvings reach f64's resolution.
    let (mut lo, mut hi) = (0.0, 1.0);
    while student_t_cdf(hi, df) < p {
        hi *= 2.0;
        if hi > 1e12 {
            return f64::INFINITY;
        }
    }
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if student_t_cdf(mid, df) < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// P(T ≤ t) for Student's t with `df` degrees of freedom, t ≥ 0: 1 − ½ I_x(df/2, ½) with
/// x = df / (df + t²).
fn student_t_cdf(t: f64, df: f64) -> f64 {
    1.0 - 0.5 * regularized_incomplete_beta(df / (df + t * t), df / 2.0, 0.5)
}

/// I_x(a, b), by its continued fraction (evaluated with the modified Lentz method) on the
/// side of the mean where it converges fast.
fn regularized_incomplete_beta(x: f64, a: f64, b: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    if x >= 1.0 {
        return 1.0;
    }
    let ln_front = ln_gamma(a + b) - ln_gamma(a) - ln_gamma(b) + a * x.ln() + b * (1.0 - x).ln();
    if x < (a + 1.0) / (a + b + 2.0) {
        ln_front.exp() * beta_fraction(x, a, b) / a
    } else {
        1.0 - ln_front.exp() * beta_fraction(1.0 - x, b, a) / b
    }
}

/// The continued fraction of the incomplete beta function: 1 / (1 + d₁ / (1 + d₂ / …)) with
/// d₂ₘ₊₁ = −(a+m)(a+b+m)x / ((a+2m)(a+2m+1)) and d₂ₘ = m(b−m)x / ((a+2m−1)(a+2m)).
fn beta_fraction(x: f64, a: f64, b: f64) -> f64 {
    const TINY: f64 = 1e-300;
    let mut c = 1.0;
    let mut d = 1.0 - (a + b) * x / (a + 1.0);
    if d.abs() < TINY {
        d = TINY;
    }
    d = 1.0 / d;
    let mut f = d;
    for m in 1..10_000 {
        let m = m as f64;
        for numerator in [
            m * (b - m) * x / ((a + 2.0 * m - 1.0) * (a + 2.0 * m)),
            -(a + m) * (a + b + m) * x / ((a + 2.0 * m) * (a + 2.0 * m + 1.0)),
        ] {
            d = 1.0 + numerator * d;
            if d.abs() < TINY {
                d = TINY;
            }
            c = 1.0 + numerator / c;
            if c.abs() < TINY {
                c = TINY;
            }
            d = 1.0 / d;
            f *= d * c;
        }
        if (d * c - 1.0).abs() < 1e-15 {
            break;
        }
    }
    f
}

/// ln Γ(z) for z > 0 (Lanczos' approximation, g = 7, nine coefficients; relative error
/// about 1e-15).
fn ln_gamma(z: f64) -> f64 {
    const G: f64 = 7.0;
    const COEFFICIENTS: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if z < 0.5 {
        // Reflection: Γ(z) Γ(1 − z) = π / sin(πz).
        return (std::f64::consts::PI / (std::f64::consts::PI * z).sin()).ln() - ln_gamma(1.0 - z);
    }
    let z = z - 1.0;
    let mut sum = COEFFICIENTS[0];
    for (i, c) in COEFFICIENTS.iter().enumerate().skip(1) {
        sum += c / (z + i as f64);
    }
    let t = z + G + 0.5;
    0.5 * (2.0 * std::f64::consts::PI).ln() + (z + 0.5) * t.ln() - t + sum.ln()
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
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn the_interquartile_mean_ignores_the_outer_quarters() {
        assert_eq!(interquartile_mean(&[100.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, -100.0]), 3.5);
        assert_eq!(interquartile_mean(&[2.0, 4.0]), 3.0);
    }

    #[test]
    fn student_t_quantiles_match_the_tables() {
        // Two-sided 95% critical values from any table of Student's t.
        for (df, t) in [
            (1.0, 12.706),
            (2.0, 4.303),
            (4.0, 2.776),
            (9.0, 2.262),
            (30.0, 2.042),
            (1e9, 1.960),
        ] {
            let q = student_t_quantile(0.975, df);
            assert!((q - t).abs() < 1e-3, "df {df}: {q} against {t}");
        }
        assert!((student_t_quantile(0.025, 9.0) + 2.262).abs() < 1e-3);
        assert!((ln_gamma(5.0) - 24f64.ln()).abs() < 1e-12);
    }

    #[test]
    fn the_interval_holds_the_mean_and_widens_with_the_spread_between_seeds() {
        let tight: Vec<Vec<f64>> = (0..3)
            .map(|s| (0..100).map(|e| 0.5 + 0.001 * ((e * 7 + s) % 10) as f64).collect())
            .collect();
        let spread: Vec<Vec<f64>> = (0..3)
            .map(|s| (0..100).map(|e| 0.2 + 0.3 * s as f64 + 0.01 * (e % 3) as f64).collect())
            .collect();
        let [lo, hi] = crossed_interval(&tight);
        let m = score_stats(&tight).mean;
        assert!(lo <= m && m <= hi && hi - lo < 0.01, "{lo} {m} {hi}");
        let [lo, hi] = crossed_interval(&spread);
        // Seeds at 0.2, 0.5, 0.8: the seed means' t interval with 2 df, ±4.30 · 0.3/√3.
        assert!(lo < 0.0 && hi > 1.0, "{lo} {hi}");
        assert_eq!(crossed_interval(&spread), crossed_interval(&spread));
    }

    #[test]
    fn the_spread_names_the_worst_seed() {
        let s = seed_spread(&[(0, 0.9), (1, 0.5), (2, 0.7)]).unwrap();
        assert_eq!(
            s.worst_seed,
            WorstSeed {
                seed: 1,
                normalized: 0.5
            }
        );
        assert!((s.seed_sd - 0.2).abs() < 1e-12);
        assert!(seed_spread(&[]).is_none());
        assert!(few_seeds_caution(3).is_some() && few_seeds_caution(10).is_none());
    }

    #[test]
    fn improvement_compares_the_same_episode_and_counts_ties_half() {
        let x = vec![vec![1.0, 0.0, 2.0]];
        let y = vec![vec![0.0, 1.0, 2.0], vec![0.5, 0.5, 3.0]];
        // Pairs: (1>0, 0<1, 2=2) and (1>0.5, 0<0.5, 2<3): 2 wins + 1 tie of 6.
        assert!((probability_of_improvement(&x, &y) - 2.5 / 6.0).abs() < 1e-12);
        assert!(probability_of_improvement(&[], &y).is_nan());
    }

    /// Spreads of the committed cells' normalised scores (standard deviations of the seed
    /// effect, the episode effect shared by every seed, and their interaction), estimated
    /// from the two-way ANOVA of the 3-seed benches: a steady learner on ant-goal, a
    /// confounded one on halfcheetah-speed, and one whose seeds differ most (GAIL there).
    const SPREADS: [(&str, f64, f64, f64); 3] = [
        ("ant-goal dagger", 0.02, 0.19, 0.12),
        ("halfcheetah-speed naive-bc", 0.12, 0.23, 0.15),
        ("halfcheetah-speed gail", 0.20, 0.13, 0.38),
    ];
    const EPISODES: usize = 100;
    const DRAWS: usize = 1000;

    /// One synthetic bench of `seeds` × [`EPISODES`] scores with true mean 0.5.
    fn draw(rng: &mut ChaCha8Rng, seeds: usize, (sa, sb, sc): (f64, f64, f64)) -> Vec<Vec<f64>> {
        let mut n = || -> f64 { StandardNormal.sample(&mut *rng) };
        let episode: Vec<f64> = (0..EPISODES).map(|_| sb * n()).collect();
        (0..seeds)
            .map(|_| {
                let a = sa * n();
                episode.iter().map(|b| 0.5 + a + b + sc * n()).collect()
            })
            .collect()
    }

    /// How often `interval` of [`DRAWS`] synthetic benches covers the true mean 0.5.
    fn coverage(seeds: usize, spread: (f64, f64, f64), mut interval: impl FnMut(&[Vec<f64>]) -> [f64; 2]) -> f64 {
        let mut rng = ChaCha8Rng::seed_from_u64(seeds as u64);
        let hits = (0..DRAWS)
            .filter(|_| {
                let [lo, hi] = interval(&draw(&mut rng, seeds, spread));
                lo <= 0.5 && 0.5 <= hi
            })
            .count();
        hits as f64 / DRAWS as f64
    }

    /// The percentile bootstrap that draws the shared episodes once per resample, then the
    /// seeds (the mended form of the bootstrap this module used before): kept here only to
    /// measure its coverage beside the interval the summaries use.
    fn crossed_bootstrap(scores: &[Vec<f64>], resamples: usize, rng: &mut ChaCha8Rng) -> [f64; 2] {
        let (s, e) = (scores.len(), scores[0].len());
        let mut means: Vec<f64> = (0..resamples)
            .map(|_| {
                let episodes: Vec<usize> = (0..e).map(|_| rng.random_range(0..e)).collect();
                let mut sum = 0.0;
                for _ in 0..s {
                    let row = &scores[rng.random_range(0..s)];
                    sum += episodes.iter().map(|&j| row[j]).sum::<f64>();
                }
                sum / (s * e) as f64
            })
            .collect();
        means.sort_by(f64::total_cmp);
        let q = |p: f64| means[((resamples - 1) as f64 * p).round() as usize];
        [q(0.025), q(0.975)]
    }

    /// The coverage the summaries' interval reaches, at 3, 5 and 10 seeds, beside the
    /// crossed percentile bootstrap's (printed: docs/learners.md shows the table).
    #[test]
    fn coverage_of_the_interval_of_the_mean_at_3_5_and_10_seeds() {
        for (name, sa, sb, sc) in SPREADS {
            for seeds in [3, 5, 10] {
                let ours = coverage(seeds, (sa, sb, sc), crossed_interval);
                let mut rng = ChaCha8Rng::seed_from_u64(99);
                let boot = coverage(seeds, (sa, sb, sc), |s| crossed_bootstrap(s, 400, &mut rng));
                println!("coverage {name}: {seeds} seeds: t interval {ours:.3}, percentile bootstrap {boot:.3}");
                if seeds == 10 {
                    assert!(ours >= 0.93, "{name}, 10 seeds: the interval covers {ours}");
                }
                // Conservative where it errs, never far below nominal.
                assert!(ours >= 0.92, "{name}, {seeds} seeds: the interval covers {ours}");
            }
        }
    }

    /// The gap's interval covers the true difference as often, two learners drawn on the
    /// same episodes with correlated episode effects.
    #[test]
    fn coverage_of_the_interval_of_a_gap_at_10_seeds() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut hits = 0;
        for _ in 0..DRAWS {
            let mut n = || -> f64 { StandardNormal.sample(&mut rng) };
            let shared: Vec<f64> = (0..EPISODES).map(|_| 0.2 * n()).collect();
            let mut side = |mu: f64, sa: f64, own: f64, sc: f64| -> Vec<Vec<f64>> {
                let own_b: Vec<f64> = (0..EPISODES).map(|_| own * n()).collect();
                (0..10)
                    .map(|_| {
                        let a = sa * n();
                        (0..EPISODES)
                            .map(|j| mu + a + shared[j] + own_b[j] + sc * n())
                            .collect()
                    })
                    .collect()
            };
            let x = side(0.6, 0.05, 0.1, 0.12);
            let y = side(0.5, 0.10, 0.1, 0.15);
            let [lo, hi] = gap_stats(&x, &y).ci95;
            hits += usize::from(lo <= 0.1 && 0.1 <= hi);
        }
        let covered = hits as f64 / DRAWS as f64;
        println!("coverage of the gap at 10 seeds: {covered:.3}");
        assert!(covered >= 0.93, "the gap's interval covers {covered}");
    }
}
