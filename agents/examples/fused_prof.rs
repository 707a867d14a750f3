//! Times the fused hidden-layer tail against the layer's matmul on one PPO minibatch
//! (1024 × 64), one thread: `cargo run --release -p agents --example fused_prof`.
use candle_core::{DType, Device, Tensor};
use std::time::Instant;

fn main() -> candle_core::Result<()> {
    agents::configure_threads(1);
    let x = Tensor::randn(0f32, 1.0, (1024, 64), &Device::Cpu)?;
    let w = Tensor::randn(0f32, 0.1, (64, 64), &Device::Cpu)?;
    let bias = Tensor::zeros(64, DType::F32, &Device::Cpu)?;
    let aff = Tensor::ones((2, 64), DType::F32, &Device::Cpu)?;
    let n = 2000;
    let t = Instant::now();
    for _ in 0..n {
        agents::numerics::fused::elu_layer_norm(&x, &bias, &aff)?;
    }
    let tail = t.elapsed().as_secs_f64() / n as f64;
    let t = Instant::now();
    for _ in 0..n {
        x.matmul(&w.t()?)?;
    }
    let matmul = t.elapsed().as_secs_f64() / n as f64;
    println!(
        "1024×64: ELU+LayerNorm {:.1} µs, matmul 64×64 {:.1} µs",
        tail * 1e6,
        matmul * 1e6
    );
    Ok(())
}
