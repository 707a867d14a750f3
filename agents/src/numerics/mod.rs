//! Small-network numerics: layers, fused kernels, the GRU, AdamW, normalisers, the probe.

pub mod fastmath;
pub mod fused;
pub mod gru;
pub mod nn;
pub mod normalizer;
pub mod optim;
pub mod probe;
