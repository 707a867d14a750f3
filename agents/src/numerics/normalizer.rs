//! Running mean and variance of observations (Chan et al.'s parallel update), frozen after
//! training and saved with the checkpoint so that the policy sees the inputs it learned on.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunningNorm {
    pub mean: Vec<f64>,
    pub var: Vec<f64>,
    pub count: f64,
    /// Normalised values are clipped to ±clip.
    pub clip: f64,
    /// A frozen normaliser ignores updates.
    pub frozen: bool,
}

impl RunningNorm {
    pub fn new(dim: usize) -> RunningNorm {
        RunningNorm {
            mean: vec![0.0; dim],
            var: vec![1.0; dim],
            count: 1e-4,
            clip: 10.0,
            frozen: false,
        }
    }

    /// A frozen normaliser with zero mean and unit variance: the identity until it is
    /// fitted on data.
    pub fn identity(dim: usize) -> RunningNorm {
        RunningNorm {
            frozen: true,
            ..RunningNorm::new(dim)
        }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Why these statistics cannot have come from data, if they cannot: a mean or variance
    /// that is not finite, a negative variance, a clip or count that is not positive.
    pub fn check(&self) -> std::result::Result<(), String> {
        if self.var.len() != self.mean.len() {
            return Err(format!(
                "the normaliser has {} means but {} variances",
                self.mean.len(),
                self.var.len()
            ));
        }
        if let Some(i) = self.mean.iter().position(|m| !m.is_finite()) {
            return Err(format!("the normaliser's mean {i} is {}", self.mean[i]));
        }
        if let Some(i) = self.var.iter().position(|v| !v.is_finite() || *v < 0.0) {
            return Err(format!(
                "the normaliser's variance {i} is {} (a variance is finite and not negative)",
                self.var[i]
            ));
        }
        if self.clip.is_nan() || self.clip <= 0.0 {
            return Err(format!("the normaliser's clip is {} (it must be positive)", self.clip));
        }
        if !self.count.is_finite() || self.count <= 0.0 {
            return Err(format!(
                "the normaliser's count is {} (it must be positive)",
                self.count
            ));
        }
        Ok(())
    }

    /// Folds a batch of rows (each of length `dim`) into the statistics.
    pub fn update(&mut self, rows: &[Vec<f64>]) {
        if self.frozen || rows.is_empty() {
            return;
        }
        let n = rows.len() as f64;
        let dim = self.dim();
        for i in 0..dim {
            let batch_mean = rows.iter().map(|r| r[i]).sum::<f64>() / n;
            let batch_var = rows.iter().map(|r| (r[i] - batch_mean).powi(2)).sum::<f64>() / n;
            let delta = batch_mean - self.mean[i];
            let total = self.count + n;
            self.mean[i] += delta * n / total;
            let m2 = self.var[i] * self.count + batch_var * n + delta * delta * self.count * n / total;
            self.var[i] = m2 / total;
        }
        self.count += n;
    }

    /// Gives the dimensions `range` one shared scale, the root mean of their variances
    /// (their means stay their own). For a group of like quantities, such as the Ant's
    /// contact forces, this keeps a dimension that is nearly constant in the data from
    /// turning a rare value into a huge input.
    pub fn share_scale(&mut self, range: std::ops::Range<usize>) {
        let n = range.len().max(1) as f64;
        let pooled = self.var[range.clone()].iter().sum::<f64>() / n;
        self.var[range].fill(pooled);
    }

    /// Normalises one row into `out` as f32. One `extend` of a map over the zipped slices,
    /// not a push per value, so that the loop vectorises (it is run on every input row of
    /// every gradient step).
    pub fn normalize_into(&self, row: &[f64], out: &mut Vec<f32>) {
        let clip = self.clip;
        out.extend(row.iter().zip(&self.mean).zip(&self.var).map(|((x, m), v)| {
            let z = (x - m) / (v + 1e-8).sqrt();
            z.clamp(-clip, clip) as f32
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batched_updates_match_the_whole_sample_statistics() {
        let rows: Vec<Vec<f64>> = (0..100).map(|i| vec![i as f64, (i * i) as f64 * 0.01]).collect();
        let mut norm = RunningNorm::new(2);
        for chunk in rows.chunks(7) {
            norm.update(chunk);
        }
        let mean0 = 49.5;
        let var0 = rows.iter().map(|r| (r[0] - mean0).powi(2)).sum::<f64>() / 100.0;
        assert!((norm.mean[0] - mean0).abs() < 1e-3);
        assert!((norm.var[0] - var0).abs() / var0 < 1e-3);
        norm.frozen = true;
        norm.update(&[vec![1e9, 1e9]]);
        assert!((norm.mean[0] - mean0).abs() < 1e-3, "frozen statistics do not move");
        let mut out = Vec::new();
        norm.normalize_into(&[1e9, mean0], &mut out);
        assert_eq!(out[0], 10.0, "clipped");
    }

    #[test]
    fn a_shared_scale_keeps_a_rare_value_of_a_near_constant_dimension_small() {
        // Dimension 1 is 0 but for one row in a hundred; dimension 2 varies as much as 0.
        let rows: Vec<Vec<f64>> = (0..100)
            .map(|i| vec![i as f64 * 0.01, if i == 7 { 1.0 } else { 0.0 }, (i % 2) as f64])
            .collect();
        let mut norm = RunningNorm::new(3);
        norm.update(&rows);
        let mut alone = Vec::new();
        norm.normalize_into(&[0.5, 1.0, 0.5], &mut alone);
        assert!(alone[1] > 9.0, "per dimension the rare value reads as {}", alone[1]);
        norm.share_scale(1..3);
        assert_eq!(norm.var[1], norm.var[2]);
        assert!((norm.var[1] - (0.0099 + 0.25) / 2.0).abs() < 1e-5, "{}", norm.var[1]);
        let mut shared = Vec::new();
        norm.normalize_into(&[0.5, 1.0, 0.5], &mut shared);
        assert!(shared[1] < 3.0, "with the group's scale it reads as {}", shared[1]);
        assert_eq!(alone[0], shared[0], "other dimensions are untouched");
    }
}
