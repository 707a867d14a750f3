//! How much one ant-goal indicator reveals the goal: the R² of a linear read-out of the
//! goal's offset from the torso (goal − xy) from the indicator alone, at a few steps of
//! random-policy episodes, for each encoding and noise level.
//!
//! `cargo run --release -p agents --example indicator_r2 [episodes]`
use agents::numerics::probe::LinearProbe;
use envs::{AntIndicator, EnvKind, EnvOptions};
use rand::SeedableRng;

fn main() {
    let episodes: u64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let steps = [1usize, 10, 50, 199];
    let settings = [
        (AntIndicator::Polar, 0.1),
        (AntIndicator::Cartesian, 3.0),
        (AntIndicator::Cartesian, 5.0),
        (AntIndicator::Cartesian, 8.0),
    ];
    println!(
        "encoding    sigma  {}",
        steps.map(|t| format!("R2(t={t:>3})")).join("  ")
    );
    for (encoding, sigma) in settings {
        let options = EnvOptions {
            indicator: Some(encoding),
            indicator_noise: Some(sigma),
            ..Default::default()
        };
        // Per step of interest: the indicators and the offsets (goal − xy) of every episode.
        type Rows = Vec<Vec<f64>>;
        let mut rows: Vec<(Rows, Rows)> = vec![(Vec::new(), Vec::new()); steps.len()];
        for seed in 0..episodes {
            let mut env = match EnvKind::AntGoal.make(&options) {
                Ok(env) => env,
                Err(e) => return eprintln!("error: {e}"),
            };
            let space = env.spec().action_space.clone();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            if let Err(e) = env.reset(seed) {
                return eprintln!("error: {e}");
            }
            let goal = env.latent();
            let mut buf = Vec::new();
            for t in 1..=*steps.iter().max().unwrap_or(&1) {
                let step = match env.step(space.sample(&mut rng, &mut buf)) {
                    Ok(s) => s,
                    Err(e) => return eprintln!("error: {e}"),
                };
                if let Some(i) = steps.iter().position(|&s| s == t) {
                    let o = &step.obs.imitator;
                    rows[i].0.push(o[113..115].to_vec());
                    rows[i].1.push(vec![goal[0] - o[0], goal[1] - o[1]]);
                }
            }
        }
        // Fitted on the first half of the episodes, scored on the second.
        let half = episodes as usize / 2;
        let r2: Vec<String> = rows
            .iter()
            .map(|(x, y)| {
                format!(
                    "{:>10.3}",
                    LinearProbe::fit(&x[..half], &y[..half]).r2(&x[half..], &y[half..])
                )
            })
            .collect();
        println!("{:<10} {sigma:>5}  {}", encoding.name(), r2.join("  "));
    }
}
