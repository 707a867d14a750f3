//! Linear probes: least-squares maps y ≈ W·x + b, to ask how much of θ a representation
//! (an indicator, a belief) carries.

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
        let n = x.first().map_or(0, Vec::len) + 1;
        let targets = y.first().map_or(0, Vec::len);
        let mut a = vec![vec![0.0; n]; n];
        let mut rhs = vec![vec![0.0; n]; targets];
        for (xi, yi) in x.iter().zip(y) {
            let f: Vec<f64> = xi.iter().copied().chain(std::iter::once(1.0)).collect();
            for i in 0..n {
                for j in 0..n {
                    a[i][j] += f[i] * f[j];
                }
                for (k, r) in rhs.iter_mut().enumerate() {
                    r[i] += f[i] * yi[k];
                }
            }
        }
        for (i, row) in a.iter_mut().enumerate() {
            row[i] += 1e-6;
        }
        LinearProbe {
            weights: rhs.into_iter().map(|r| solve(a.clone(), r)).collect(),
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

/// Gaussian elimination with partial pivoting (small, well-conditioned systems).
fn solve(mut a: Vec<Vec<f64>>, mut b: Vec<f64>) -> Vec<f64> {
    let n = b.len();
    for col in 0..n {
        let pivot = (col..n)
            .max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))
            .unwrap_or(col);
        a.swap(col, pivot);
        b.swap(col, pivot);
        let d = a[col][col];
        if d.abs() < 1e-12 {
            continue;
        }
        let (top, rest) = a.split_at_mut(col + 1);
        let pivot_row = &top[col];
        for (offset, row) in rest.iter_mut().enumerate() {
            let f = row[col] / d;
            for (x, p) in row[col..].iter_mut().zip(&pivot_row[col..]) {
                *x -= f * p;
            }
            b[col + 1 + offset] -= f * b[col];
        }
    }
    let mut x = vec![0.0; n];
    for row in (0..n).rev() {
        let s: f64 = (row + 1..n).map(|k| a[row][k] * x[k]).sum();
        x[row] = if a[row][row].abs() < 1e-12 {
            0.0
        } else {
            (b[row] - s) / a[row][row]
        };
    }
    x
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
