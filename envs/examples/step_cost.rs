//! Fixed work for instruction counting (noise-free on a shared machine):
//!
//! ```text
//! cargo build --release -p envs --example step_cost
//! valgrind --tool=callgrind target/release/examples/step_cost ant-goal env
//! valgrind --tool=callgrind target/release/examples/step_cost ant-goal raw
//! ```
//! `env` runs 1000 steps through the `Env` trait, `raw` the same actions from the same
//! reset states as bare `mj_step` × frame skip on the same model; the ratio of the two
//! instruction totals is the environment's overhead.

use envs::{Action, Data, EnvKind, EnvOptions};
use std::process::ExitCode;

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().collect();
    let (Some(kind), Some(mode)) = (args.get(1).and_then(|k| k.parse::<EnvKind>().ok()), args.get(2)) else {
        eprintln!("usage: step_cost halfcheetah-speed|ant-goal env|raw");
        return ExitCode::FAILURE;
    };
    let Ok(mut env) = kind.make(&EnvOptions::default()) else {
        eprintln!("cannot build {kind}");
        return ExitCode::FAILURE;
    };
    let spec = env.spec().clone();
    let Some(model) = env.physics().map(|d| d.model().clone()) else {
        eprintln!("{kind} is not a MuJoCo environment");
        return ExitCode::FAILURE;
    };
    let mut data = Data::new(&model);
    let action = |n: usize| -> Vec<f64> {
        (0..spec.action_dim)
            .map(|j| (((n * 7 + j * 3) % 13) as f64) / 6.5 - 1.0)
            .collect()
    };
    let start_raw = |env: &mut Box<dyn envs::Env>, data: &mut Data, seed: u64| {
        let _ = env.reset(seed);
        if let Some(d) = env.physics() {
            data.reset();
            data.qpos_mut().copy_from_slice(d.qpos());
            data.qvel_mut().copy_from_slice(d.qvel());
        }
    };
    let _ = env.reset(0);
    if mode == "raw" {
        start_raw(&mut env, &mut data, 0);
    }
    for n in 0..1000 {
        let a = action(n);
        if mode == "env" {
            match env.step(Action::Continuous(&a)) {
                Ok(step) if step.done => {
                    let _ = env.reset(n as u64);
                }
                Ok(_) => {}
                Err(e) => {
                    eprintln!("{e}");
                    return ExitCode::FAILURE;
                }
            }
        } else {
            data.ctrl_mut().copy_from_slice(&a);
            for _ in 0..spec.frame_skip {
                data.step();
            }
            if (n + 1) % spec.horizon == 0 {
                start_raw(&mut env, &mut data, n as u64);
            }
        }
    }
    ExitCode::SUCCESS
}
