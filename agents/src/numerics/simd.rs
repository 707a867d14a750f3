//! The fused ops' loops compiled for the widest vector unit of the CPU they run on.
//!
//! The binary is built for x86-64's baseline (SSE2, four floats per instruction), which
//! keeps candle's own hand-vectorised reductions on the summation order every result so
//! far was trained with; gemm already picks its AVX2 or AVX-512 kernels at run time. The
//! loops of `fused`, `gru` and `optim` are plain Rust: the compiler may vectorise them but
//! never reorders a floating-point sum nor fuses a multiply and an add, so building them
//! for AVX2 changes how fast they run and not one bit of what they compute (the smoke
//! trainings of every learner are byte-identical with and without). `pulp` reads the
//! CPU's features once and runs the closure inside a function compiled for them; on a CPU
//! without AVX2 it runs the baseline code.

/// Runs `f` compiled for this CPU's vector unit. Mark the closure `#[inline(always)]`:
/// pulp calls it from one function per instruction set, and a closure that is not inlined
/// into them is compiled once, for the baseline. What it calls must be inlined too
/// (`#[inline(always)]` helpers; iterator adaptors are).
#[inline(always)]
pub fn vectorized<R>(f: impl FnOnce() -> R) -> R {
    pulp::Arch::new().dispatch(f)
}

#[cfg(test)]
mod tests {
    use super::vectorized;
    use crate::numerics::fastmath::{sigmoid, tanh};
    use crate::numerics::fused::elu;

    /// The kinds of arithmetic the fused loops do: the polynomial exponentials, divisions,
    /// square roots, selects and running sums.
    #[inline(always)]
    fn kernel(x: &[f32]) -> (Vec<f32>, f32) {
        let y: Vec<f32> = x
            .iter()
            .map(|&v| sigmoid(v) * tanh(0.5 * v) + elu(v) / (1.0 + v * v).sqrt())
            .collect();
        let total = y.iter().sum::<f32>();
        (y, total)
    }

    #[test]
    fn the_vector_unit_gives_the_baselines_bits() {
        let x: Vec<f32> = (0..4099).map(|i| (i as f32 * 0.377).sin() * 30.0).collect();
        let (plain, plain_total) = kernel(&x);
        let (wide, wide_total) = vectorized(
            #[inline(always)]
            || kernel(&x),
        );
        let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&plain), bits(&wide));
        assert_eq!(plain_total.to_bits(), wide_total.to_bits());
    }
}
