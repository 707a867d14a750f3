//! Prints the exact imitators' per-step best-arm probabilities (the paper's Figure 7.4
//! ground truth): `cargo run --release -p agents --example bandit_truth [episodes]`.
use agents::acting::policy::BatchPolicy;
use agents::bandit::truth::{best_arm_curves, Evidence, ExactActor};
use envs::BanditParams;

fn main() {
    let episodes = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(5000);
    let params = BanditParams::default();
    println!("episodes {episodes}; columns: t, conditional online, conditional expert, interventional online, interventional expert");
    let run = |e| {
        best_arm_curves(
            |b| Ok(Box::new(ExactActor::new(e, &params, b)) as Box<dyn BatchPolicy>),
            episodes,
            0,
        )
    };
    match (run(Evidence::Conditional), run(Evidence::Interventional)) {
        (Ok(c), Ok(i)) => {
            for t in [0, 1, 2, 5, 10, 20, 50, 99] {
                println!(
                    "{t:>3} {:.3} {:.3} {:.3} {:.3}",
                    c.online[t], c.expert[t], i.online[t], i.expert[t]
                );
            }
        }
        (Err(e), _) | (_, Err(e)) => eprintln!("error: {e}"),
    }
}
