//! Linear probes: least-squares maps y ≈ W·x + b, to ask how much of θ a representation
//! (an indicator, a belief) carries.

use nalgebra::DMatrix;

/// A fitted map from features to targets.
#[derive(Debug, Clone)]
pub struct LinearProbe {
    /// Per target: weights of the features, then the bias.
    weights: Vec<Vec<f64>>,
}

impl LinearProbe {
    /// Least squares over the rows (with a tiny ridge so that constant features do not make
    /// the normal equations singular). `x` and `y` have one row per sample.
    pub fn fit(x: &[Vec<f64>], y: &[Vec<f64>]) -> LinearProbe {
        let features = x.first().map_or(0, Vec::len);
        let targets = y.first().map_or(0, Vec::len);
        // Design matrix with a bias column; the ridge keeps XᵀX positive definite.
        let design = DMatrix::from_fn(x.len(), features + 1, |i, j| x[i].get(j).copied().unwrap_or(1.0));
        let y = DMatrix::from_fn(y.len(), targets, |i, k| y[i][k]);
        let normal = design.tr_mul(&design) + DMatrix::identity(features + 1, features + 1) * 1e-6;
        let rhs = design.tr_mul(&y);
        let solution = match normal.clone().cholesky() {
            Some(c) => c.solve(&rhs),
            None => normal
                .lu()
                .solve(&rhs)
                .unwrap_or_else(|| DMatrix::zeros(features + 1, targets)),
        };
        LinearProbe {
            weights: solution.column_iter().map(|w| w.iter().copied().collect()).collect(),
        }
    }

    pub fn predict(&self, x: &[f64]) -> Vec<f64> {
        self.weights
            .iter()
            .map(|w| x.iter().chain(std::iter::once(&1.0)).zip(w).map(|(a, b)| a * b).sum())
            .collect()
    }

    /// The fraction of the targets' variance the probe explains on these rows, pooled over
    /// the target dimensions: 1 − Σ residual² / Σ (y − ȳ)².
    pub fn r2(&self, x: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
        let targets = y.first().map_or(0, Vec::len);
        let n = y.len().max(1) as f64;
        let means: Vec<f64> = (0..targets).map(|k| y.iter().map(|r| r[k]).sum::<f64>() / n).collect();
        let (mut residual, mut total) = (0.0, 0.0);
        for (xi, yi) in x.iter().zip(y) {
            for (k, p) in self.predict(xi).iter().enumerate() {
                residual += (yi[k] - p).powi(2);
                total += (yi[k] - means[k]).powi(2);
            }
        }
        1.0 - residual / total.max(f64::MIN_POSITIVE)
    }
}

/// Out-of-sample R² of a probe y ≈ W·x + b: fitted on the even rows and scored on the odd
/// ones, and the reverse, averaged.
pub fn two_fold_r2(x: &[Vec<f64>], y: &[Vec<f64>]) -> f64 {
    let half = |parity: usize| -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        (0..x.len().min(y.len()))
            .filter(|i| i % 2 == parity)
            .map(|i| (x[i].clone(), y[i].clone()))
            .unzip()
    };
    let ((xe, ye), (xo, yo)) = (half(0), half(1));
    0.5 * (LinearProbe::fit(&xe, &ye).r2(&xo, &yo) + LinearProbe::fit(&xo, &yo).r2(&xe, &ye))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_linear_map_and_scores_it() {
        // y = [2·x₀ − x₁ + 3, x₁] exactly, and a feature that is constant.
        let x: Vec<Vec<f64>> = (0..20).map(|i| vec![i as f64, (i * i % 7) as f64, 1.0]).collect();
        let y: Vec<Vec<f64>> = x.iter().map(|r| vec![2.0 * r[0] - r[1] + 3.0, r[1]]).collect();
        let probe = LinearProbe::fit(&x, &y);
        let p = probe.predict(&[4.0, 2.0, 1.0]);
        assert!((p[0] - 9.0).abs() < 1e-4 && (p[1] - 2.0).abs() < 1e-4, "{p:?}");
        assert!(probe.r2(&x, &y) > 0.999_999);
        // Targets unrelated to the features: nothing explained out of sample.
        let noise: Vec<Vec<f64>> = (0..20).map(|i| vec![((i * 37) % 11) as f64]).collect();
        let fitted = LinearProbe::fit(&x[..10], &noise[..10]);
        assert!(fitted.r2(&x[10..], &noise[10..]) < 0.5);
    }
}
