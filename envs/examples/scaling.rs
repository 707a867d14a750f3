//! Where parallel stepping loses time, in one run: one env on one thread; T threads that
//! each step their own share with no synchronisation (the machine's ceiling); rayon's
//! work-stealing `par_iter_mut` over the batch in lockstep; and `VecEnv` (a fixed split,
//! the caller taking the first share). The choice in `envs/src/vec_env.rs` rests on it:
//!   cargo run --release -p envs --example scaling -- [ENV] [ENVS] [SECONDS]
use envs::{Action, Env, EnvError, EnvKind, EnvOptions, Step, VecEnv};
use rayon::prelude::*;
use std::time::{Duration, Instant};

const ACTIONS: usize = 1024;

fn actions(dim: usize) -> Vec<Vec<f64>> {
    (0..ACTIONS)
        .map(|i| {
            (0..dim)
                .map(|j| ((i * 7 + j * 13) % 200) as f64 / 100.0 - 1.0)
                .collect()
        })
        .collect()
}

fn act(kind: EnvKind, a: &[f64], i: usize) -> Action<'_> {
    if kind == EnvKind::Bandit {
        Action::Discrete(i % 5)
    } else {
        Action::Continuous(a)
    }
}

fn make(kind: EnvKind, n: usize) -> Result<Vec<Box<dyn Env>>, EnvError> {
    (0..n).map(|_| kind.make(&EnvOptions::default())).collect()
}

/// `n` envs stepped one after another on this thread.
fn own(kind: EnvKind, n: usize, time: Duration) -> Result<f64, EnvError> {
    let mut envs = make(kind, n)?;
    let acts = actions(envs[0].spec().action_dim);
    for (i, e) in envs.iter_mut().enumerate() {
        e.reset(i as u64)?;
    }
    let start = Instant::now();
    let mut steps = 0usize;
    while start.elapsed() < time {
        for (i, e) in envs.iter_mut().enumerate() {
            if e.step(act(kind, &acts[(steps + 37 * i) % ACTIONS], steps))?.done {
                e.reset(steps as u64)?;
            }
        }
        steps += 1;
    }
    Ok((steps * n) as f64 / start.elapsed().as_secs_f64())
}

type StepFn = dyn Fn(&mut VecEnv, &[Action]) -> Vec<Result<Step, EnvError>>;

/// A batch of `n` stepped in lockstep by `step`.
fn lockstep(kind: EnvKind, n: usize, time: Duration, step: &StepFn) -> Result<f64, EnvError> {
    let mut v = VecEnv::new(make(kind, n)?);
    let acts = actions(v.envs()[0].spec().action_dim);
    v.reset(&(0..n as u64).collect::<Vec<_>>())?;
    let start = Instant::now();
    let mut b = 0usize;
    while start.elapsed() < time {
        let batch: Vec<Action> = (0..n).map(|i| act(kind, &acts[(b + 37 * i) % ACTIONS], b)).collect();
        for (i, r) in step(&mut v, &batch).into_iter().enumerate() {
            if r?.done {
                v.envs_mut()[i].reset(b as u64)?;
            }
        }
        b += 1;
    }
    Ok((b * n) as f64 / start.elapsed().as_secs_f64())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let kind: EnvKind = args.next().unwrap_or_else(|| "halfcheetah-speed".into()).parse()?;
    let n: usize = args.next().map_or(Ok(16), |s| s.parse())?;
    let time = Duration::from_secs_f64(args.next().map_or(Ok(3.0), |s| s.parse())?);
    let threads = rayon::current_num_threads();
    let one = own(kind, 1, time)?;
    let ceiling: f64 = std::thread::scope(|s| {
        let hs: Vec<_> = (0..threads).map(|_| s.spawn(|| own(kind, n / threads, time))).collect();
        hs.into_iter()
            .map(|h| h.join().expect("a stepping thread panicked"))
            .sum::<Result<f64, _>>()
    })?;
    let stealing = lockstep(kind, n, time, &|v, batch| {
        v.envs_mut()
            .par_iter_mut()
            .zip(batch)
            .map(|(e, &a)| e.step(a))
            .collect()
    })?;
    let vec_env = lockstep(kind, n, time, &|v, batch| v.step(batch))?;
    println!(
        "{kind}, {n} envs, {threads} threads, env steps/s: one thread {one:.0}; independent threads {ceiling:.0} ({:.2}x); \
         rayon work stealing {stealing:.0} ({:.2}x); VecEnv {vec_env:.0} ({:.2}x)",
        ceiling / one,
        stealing / one,
        vec_env / one
    );
    Ok(())
}
