//! Learning curves: one row per training iteration with named scalars, written as CSV.

use crate::records::checkpoint::write_atomic;
use crate::Result;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::Path;

/// One row of a learning curve.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CurvePoint {
    pub iteration: usize,
    /// Gradient steps taken so far.
    pub grad_steps: usize,
    /// Losses and rollout scores of this iteration, by name.
    pub values: BTreeMap<String, f64>,
}

impl CurvePoint {
    pub fn new(iteration: usize, grad_steps: usize) -> CurvePoint {
        CurvePoint {
            iteration,
            grad_steps,
            values: BTreeMap::new(),
        }
    }

    pub fn with(mut self, name: &str, value: f64) -> CurvePoint {
        self.values.insert(name.to_string(), value);
        self
    }
}

/// Rows of the cloning learners' curves: their loss traces are averaged into this many.
pub const LOSS_CURVE_POINTS: usize = 20;

/// Averages a loss trace into about `points` rows (mean loss of each chunk of steps).
pub fn chunked(losses: &[f64], points: usize, name: &str) -> Vec<CurvePoint> {
    let mut chunks = Chunks::new(losses.len(), points, name);
    let mut rows: Vec<CurvePoint> = losses.iter().filter_map(|&l| chunks.push(l)).collect();
    rows.extend(chunks.rest());
    rows
}

/// [`chunked`] as the losses come: a trace of `len` losses in about `points` rows, each
/// row handed out as soon as its chunk is complete.
pub struct Chunks {
    name: String,
    len: usize,
    chunk: usize,
    /// Losses seen, and the sum and count of the open chunk's.
    seen: usize,
    sum: f64,
    count: usize,
}

impl Chunks {
    pub fn new(len: usize, points: usize, name: &str) -> Chunks {
        Chunks {
            name: name.to_string(),
            len,
            chunk: len.div_ceil(points.max(1)).max(1),
            seen: 0,
            sum: 0.0,
            count: 0,
        }
    }

    /// Adds the next loss; returns the row its chunk makes when it completes the chunk.
    pub fn push(&mut self, loss: f64) -> Option<CurvePoint> {
        self.seen += 1;
        self.sum += loss;
        self.count += 1;
        (self.count == self.chunk || self.seen == self.len).then(|| self.close())
    }

    /// The row of a last chunk left open (a trace shorter than `len`).
    pub fn rest(&mut self) -> Option<CurvePoint> {
        (self.count > 0).then(|| self.close())
    }

    fn close(&mut self) -> CurvePoint {
        let row =
            CurvePoint::new((self.seen - 1) / self.chunk, self.seen).with(&self.name, self.sum / self.count as f64);
        (self.sum, self.count) = (0.0, 0);
        row
    }
}

/// CSV text: `iteration,grad_steps` and then every value name that occurs (empty where a
/// row has no such value).
pub fn to_csv(curve: &[CurvePoint]) -> String {
    let mut names: Vec<&String> = curve.iter().flat_map(|p| p.values.keys()).collect();
    names.sort();
    names.dedup();
    let mut out = String::from("iteration,grad_steps");
    for n in &names {
        out.push(',');
        out.push_str(n);
    }
    out.push('\n');
    for p in curve {
        out.push_str(&format!("{},{}", p.iteration, p.grad_steps));
        for n in &names {
            out.push(',');
            if let Some(v) = p.values.get(*n) {
                out.push_str(&format!("{v}"));
            }
        }
        out.push('\n');
    }
    out
}

/// Writes the curve as CSV, atomically.
pub fn write_csv(path: &Path, curve: &[CurvePoint]) -> Result<()> {
    write_atomic(path, to_csv(curve).as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn csv_has_a_column_per_value_and_blanks_where_missing() {
        let curve = vec![
            CurvePoint::new(0, 10).with("loss", 1.5),
            CurvePoint::new(1, 20).with("loss", 1.0).with("kl", 0.25),
        ];
        assert_eq!(to_csv(&curve), "iteration,grad_steps,kl,loss\n0,10,,1.5\n1,20,0.25,1\n");
    }

    #[test]
    fn chunks_as_they_come_are_the_chunks_of_the_whole_trace() {
        for (len, points) in [(5, 2), (7, 3), (20, 20), (3, 20), (41, 20)] {
            let losses: Vec<f64> = (0..len).map(|i| (i * i) as f64).collect();
            let mut chunks = Chunks::new(len, points, "loss");
            let streamed: Vec<CurvePoint> = losses.iter().filter_map(|&l| chunks.push(l)).collect();
            assert!(chunks.rest().is_none());
            // The rows of the whole trace, cut into chunks at once.
            let chunk = len.div_ceil(points);
            let whole: Vec<CurvePoint> = losses
                .chunks(chunk)
                .enumerate()
                .map(|(i, c)| {
                    CurvePoint::new(i, i * chunk + c.len()).with("loss", c.iter().sum::<f64>() / c.len() as f64)
                })
                .collect();
            assert_eq!(streamed, whole, "{len} in {points}");
        }
    }

    #[test]
    fn chunks_average_the_losses() {
        let c = chunked(&[1.0, 3.0, 5.0, 7.0, 9.0], 2, "loss");
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].values["loss"], 3.0);
        assert_eq!(c[1].grad_steps, 5);
        assert_eq!(c[1].values["loss"], 8.0);
    }
}
