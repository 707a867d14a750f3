use candle_core::{DType, Device, Tensor};
fn main() {
    let x = Tensor::randn(0f32, 1.0, (1024, 64), &Device::Cpu).unwrap();
    let bias = Tensor::zeros(64, DType::F32, &Device::Cpu).unwrap();
    let aff = Tensor::ones((2, 64), DType::F32, &Device::Cpu).unwrap();
    for _ in 0..20 {
        let _ = agents::numerics::fused::elu_layer_norm(&x, &bias, &aff).unwrap();
    }
}
