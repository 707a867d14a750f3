//! Runs the recurrent imitator's training step for profiling:
//! `imitator_step [cpu|paper] [seconds]` (e.g. under `perf record`).
use agents::presets::Preset;
use std::time::Duration;

#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() {
    agents::configure_threads(1);
    let mut args = std::env::args().skip(1);
    let preset: Preset = args
        .next()
        .map_or(Ok(Preset::Cpu), |s| s.parse())
        .unwrap_or(Preset::Cpu);
    let seconds: f64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(5.0);
    match agents::orchestration::throughput::imitator_grad_steps(preset, Duration::from_secs_f64(seconds)) {
        Ok(r) => println!(
            "{preset}: {:.3} gradient steps/s, best step {:.3}/s ({} steps)",
            r.grad_steps_per_s, r.best_grad_steps_per_s, r.grad_steps
        ),
        Err(e) => eprintln!("error: {e}"),
    }
}
