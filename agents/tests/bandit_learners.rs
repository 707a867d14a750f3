//! Learners on the confounded bandit against its exact answers (DESIGN.md §3.3).

use agents::bandit_truth::{best_arm_curves, expert_episodes, Evidence, ExactBanditImitator};
use agents::naive_bc::{self, BcConfig};
use agents::recurrent::{ActionHead, RecurrentActor, RecurrentConfig, RecurrentPolicy};
use envs::BanditParams;
use std::time::Instant;

fn mean_abs_gap(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum::<f64>() / a.len() as f64
}

#[test]
fn naive_bc_converges_to_the_conditional_policy() {
    agents::configure_threads(0);
    let params = BanditParams::default();
    let demos = expert_episodes(&params, 2000, 0).unwrap();
    let config = RecurrentConfig {
        embed: 32,
        gru: 32,
        head: vec![32],
    };
    let policy = RecurrentPolicy::new(1, ActionHead::Categorical(5), config, 1).unwrap();
    let bc = BcConfig {
        grad_steps: 250,
        batch_episodes: 32,
        lr: 5e-3,
        weight_decay: 0.0,
        max_grad_norm: 1.0,
    };
    let t = Instant::now();
    let losses = naive_bc::train(&policy, &demos, &bc, 2).unwrap();
    eprintln!(
        "naive BC: {} steps in {:.1} s, loss {:.4} -> {:.4}",
        bc.grad_steps,
        t.elapsed().as_secs_f64(),
        losses[0],
        losses[losses.len() - 1]
    );

    let mut actor = RecurrentActor::new(&policy).unwrap();
    let learned = best_arm_curves(&mut actor, &params, 400, 10_000).unwrap();
    let mut exact = ExactBanditImitator::new(Evidence::Conditional, params.clone());
    let truth = best_arm_curves(&mut exact, &params, 400, 10_000).unwrap();
    let (online, expert) = (
        mean_abs_gap(&learned.online, &truth.online),
        mean_abs_gap(&learned.expert, &truth.expert),
    );
    eprintln!("gap to true-conditional: online {online:.4}, expert {expert:.4}");
    assert!(
        online < 0.05 && expert < 0.05,
        "online gap {online}, expert gap {expert}"
    );
}
