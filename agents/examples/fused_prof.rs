//! Times the fused hidden-layer tail, forward and forward + backward, against the layer's
//! matmul on one PPO minibatch (1024 × 64), one thread, with the binary's allocator:
//! `cargo run --release -p agents --example fused_prof`.
use candle_core::{DType, Device, Tensor, Var};
use std::time::Instant;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> candle_core::Result<()> {
    agents::configure_threads(1);
    let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (1024, 64), &Device::Cpu)?)?;
    let w = Tensor::randn(0f32, 0.1, (64, 64), &Device::Cpu)?;
    let bias = Tensor::zeros(64, DType::F32, &Device::Cpu)?;
    let aff = Tensor::ones((2, 64), DType::F32, &Device::Cpu)?;
    let n = 2000;
    let time = |f: &dyn Fn() -> candle_core::Result<()>| -> candle_core::Result<f64> {
        let t = Instant::now();
        for _ in 0..n {
            f()?;
        }
        Ok(t.elapsed().as_secs_f64() / n as f64 * 1e6)
    };
    let forward = time(&|| agents::numerics::fused::elu_layer_norm(&x, &bias, &aff).map(drop))?;
    let both = time(&|| {
        agents::numerics::fused::elu_layer_norm(&x, &bias, &aff)?
            .sum_all()?
            .backward()
            .map(drop)
    })?;
    let matmul = time(&|| x.matmul(&w.t()?).map(drop))?;
    println!("1024×64: ELU+LayerNorm {forward:.1} µs, with its backward {both:.1} µs, matmul 64×64 {matmul:.1} µs");
    Ok(())
}
