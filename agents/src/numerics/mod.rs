//! Small-network numerics: layers, fused kernels, the GRU, AdamW, normalisers, the probe, and
//! the run-time choice of vector instructions for their loops.

pub mod fastmath;
pub mod fused;
pub mod gru;
pub mod nn;
pub mod normalizer;
pub mod optim;
pub mod probe;
pub mod simd;
