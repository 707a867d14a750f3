use agents::numerics::nn::{Mlp, Params};
use agents::numerics::optim::{AdamW, AdamWConfig};
use candle_core::{Device, Tensor};
use std::time::Instant;
fn main() {
    agents::configure_threads(0);
    let b: usize = std::env::args().nth(1).map(|s| s.parse().unwrap()).unwrap_or(1024);
    let mut p = Params::new(0);
    let mlp = Mlp::new(&mut p, "m", 19, &[64, 64], 6, 1.0).unwrap();
    let mut opt = AdamW::new(p.vars(), AdamWConfig::default());
    let x = Tensor::randn(0f32, 1.0, (b, 19), &Device::Cpu).unwrap();
    let n = 50;
    let t = Instant::now();
    for _ in 0..n {
        let _ = mlp.forward(&x).unwrap().sum_all().unwrap().to_scalar::<f32>();
    }
    let fwd = t.elapsed().as_secs_f64() / n as f64;
    let t = Instant::now();
    let mut g = None;
    for _ in 0..n {
        g = Some(
            mlp.forward(&x)
                .unwrap()
                .sqr()
                .unwrap()
                .mean_all()
                .unwrap()
                .backward()
                .unwrap(),
        );
    }
    let fb = t.elapsed().as_secs_f64() / n as f64;
    let g = g.unwrap();
    let t = Instant::now();
    for _ in 0..n {
        opt.step(&g, Some(0.5)).unwrap();
    }
    let st = t.elapsed().as_secs_f64() / n as f64;
    parts(b);
    println!(
        "batch {b}: fwd {:.3} ms, fwd+bwd {:.3} ms, adam {:.3} ms",
        fwd * 1e3,
        fb * 1e3,
        st * 1e3
    );
}

#[allow(dead_code)]
fn parts(b: usize) {
    let x = Tensor::randn(0f32, 1.0, (b, 64), &Device::Cpu).unwrap();
    let w = Tensor::randn(0f32, 1.0, (64, 64), &Device::Cpu).unwrap();
    let bias = Tensor::randn(0f32, 1.0, 64, &Device::Cpu).unwrap();
    let n = 200;
    let time = |name: &str, f: &dyn Fn() -> Tensor| {
        let t = Instant::now();
        for _ in 0..n {
            let _ = f();
        }
        println!("  {name}: {:.1} us", t.elapsed().as_secs_f64() / n as f64 * 1e6);
    };
    time("matmul x w^T", &|| x.matmul(&w.t().unwrap()).unwrap());
    time("matmul x w", &|| x.matmul(&w).unwrap());
    time("broadcast_add bias", &|| x.broadcast_add(&bias).unwrap());
    time("elu", &|| x.elu(1.0).unwrap());
    time("mean_keepdim", &|| x.mean_keepdim(1).unwrap());
    let m = x.mean_keepdim(1).unwrap();
    time("broadcast_sub col", &|| x.broadcast_sub(&m).unwrap());
    time("sqr", &|| x.sqr().unwrap());
    time("add same", &|| (&x + &x).unwrap());
    let aff = Tensor::ones((2, 64), candle_core::DType::F32, &Device::Cpu).unwrap();
    time("fused elu-ln", &|| {
        agents::numerics::fused::elu_layer_norm(&x, &bias, &aff).unwrap()
    });
}
