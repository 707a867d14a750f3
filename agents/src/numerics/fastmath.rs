//! Branch-free exponentials for the fused ops' inner loops.
//!
//! libm's `expf` and `tanhf` are scalar calls (about 20–40 ns each here): in the GRU, whose
//! gates take two sigmoids and a tanh per unit and step, they were a fifth of a training
//! step. These versions are a handful of multiply-adds that the compiler vectorises.

/// eˣ for x ≤ 0: 2^(x·log₂e) split into an integer power (built in the exponent bits) and
/// a degree-6 polynomial for the fraction in [−½, ½]; relative error below 10⁻⁶. Inputs
/// below −87 give e⁻⁸⁷.
#[inline(always)]
pub fn exp_nonpositive(x: f32) -> f32 {
    let t = (x.max(-87.0)) * std::f32::consts::LOG2_E;
    // i = the integer t − ½ truncates to (t ≤ 0, so ⌈t − ½⌉), in float arithmetic only: a
    // float-to-int cast is scalar on x86-64's baseline and kept every loop that calls
    // this from vectorising. Adding and removing 1.5·2²³ rounds u to the nearest integer
    // r; r < u means it rounded down. |u| < 2²² wherever the result is used.
    let u = t - 0.5;
    let r = (u + ROUND) - ROUND;
    let i = if r < u { r + 1.0 } else { r };
    let f = t - i; // in [−0.5, 0.5]
                   // 2^f: Taylor coefficients of e^(f ln 2).
    let p = 1.0
        + f * (std::f32::consts::LN_2
            + f * (0.240_226_5
                + f * (0.055_504_11 + f * (0.009_618_129 + f * (0.001_333_355_8 + f * 0.000_154_035_3)))));
    // 2^i from the exponent field: i + 127 ∈ [1, 127] added to 2²³ sits in the low
    // mantissa bits, and the shift moves it to the exponent bits (the rest overflows out).
    f32::from_bits(((i + 127.0) + MANTISSA).to_bits() << 23) * p
}

/// 1.5·2²³: adding it rounds a float below 2²² in magnitude to an integer.
const ROUND: f32 = 12_582_912.0;
/// 2²³: a float in [2²³, 2²⁴) holds its integer part in the mantissa's low bits.
const MANTISSA: f32 = 8_388_608.0;

/// σ(x) = 1 / (1 + e⁻ˣ), from e^(−|x|) so that nothing overflows.
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    let u = exp_nonpositive(-x.abs());
    let s = 1.0 / (1.0 + u);
    if x >= 0.0 {
        s
    } else {
        u * s
    }
}

/// tanh(x) = sign(x)·(1 − e^(−2|x|)) / (1 + e^(−2|x|)).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let u = exp_nonpositive(-2.0 * x.abs());
    let t = (1.0 - u) / (1.0 + u);
    if x >= 0.0 {
        t
    } else {
        -t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exp_is_accurate_on_the_negative_axis() {
        // ELU uses eˣ − 1, so the absolute error is what reaches the network.
        for i in 0..=20_000 {
            let x = -(i as f32) * 0.005;
            let (fast, exact) = (exp_nonpositive(x), x.exp());
            assert!((fast - exact).abs() <= 1.5e-7, "x = {x}: {fast} vs {exact}");
            assert!(
                x < -10.0 || (fast - exact).abs() <= 1e-6 * exact,
                "x = {x}: {fast} vs {exact}"
            );
        }
        assert_eq!(exp_nonpositive(-1000.0), exp_nonpositive(-87.0));
    }

    /// The first form of `exp_nonpositive`, with a truncating cast for the integer power.
    fn exp_by_cast(x: f32) -> f32 {
        let t = (x.max(-87.0)) * std::f32::consts::LOG2_E;
        let i = (t - 0.5) as i32;
        let f = t - i as f32;
        let p = 1.0
            + f * (std::f32::consts::LN_2
                + f * (0.240_226_5
                    + f * (0.055_504_11 + f * (0.009_618_129 + f * (0.001_333_355_8 + f * 0.000_154_035_3)))));
        f32::from_bits(((i + 127) as u32) << 23) * p
    }

    #[test]
    fn exp_gives_the_bits_of_the_cast_form() {
        // Every 7th float from −0 down past −87 (and the clamp below), and the exact halves
        // where rounding to the nearest integer and truncating part ways.
        let mut bits = (-0.0f32).to_bits();
        while f32::from_bits(bits) > -200.0 {
            let x = f32::from_bits(bits);
            assert_eq!(exp_nonpositive(x).to_bits(), exp_by_cast(x).to_bits(), "x = {x}");
            bits += 7;
        }
        for k in 0..=260 {
            let t = -(k as f32) * 0.5;
            let x = t / std::f32::consts::LOG2_E;
            for x in [
                x,
                f32::from_bits(x.to_bits() + 1),
                f32::from_bits(x.to_bits().saturating_sub(1)),
            ] {
                assert_eq!(exp_nonpositive(x).to_bits(), exp_by_cast(x).to_bits(), "x = {x}");
            }
        }
    }

    #[test]
    fn sigmoid_and_tanh_match_libm() {
        for i in -40_000..=40_000 {
            let x = i as f32 * 0.001;
            let s = 1.0 / (1.0 + (-x).exp());
            assert!((sigmoid(x) - s).abs() <= 2e-7, "σ({x}) = {} vs {s}", sigmoid(x));
            assert!(
                (tanh(x) - x.tanh()).abs() <= 4e-7,
                "tanh({x}) = {} vs {}",
                tanh(x),
                x.tanh()
            );
        }
        for x in [-1e30f32, -100.0, 100.0, 1e30] {
            assert!(sigmoid(x).is_finite() && tanh(x).is_finite());
            assert_eq!(tanh(x).abs(), 1.0);
        }
        assert!(sigmoid(-1e30) < 1e-37 && sigmoid(1e30) == 1.0);
    }
}
