use super::support::print_json;
use clap::Args;
use envs::{EnvKind, EnvOptions, EnvSpec};
use serde::Serialize;

#[derive(Args, Debug)]
pub struct EnvsArgs {
    /// Print one JSON object on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(Serialize)]
struct EnvsOut {
    envs: Vec<EnvSpec>,
}

pub fn run(args: EnvsArgs) -> anyhow::Result<()> {
    let specs = EnvKind::ALL
        .into_iter()
        .map(|k| Ok(k.spec(&EnvOptions::default())?))
        .collect::<anyhow::Result<Vec<_>>>()?;
    if args.json {
        return print_json(&EnvsOut { envs: specs });
    }
    println!(
        "{:<18} {:>10} {:>12} {:>8} {:>8}  metric",
        "env", "expert obs", "imitator obs", "actions", "horizon"
    );
    for s in specs {
        let actions = match s.action_space {
            envs::ActionSpace::Box { .. } => format!("{}", s.action_dim),
            envs::ActionSpace::Discrete { n } => format!("{n} arms"),
        };
        println!(
            "{:<18} {:>10} {:>12} {:>8} {:>8}  {}",
            s.name, s.expert_obs_dim, s.imitator_obs_dim, actions, s.horizon, s.metric_name
        );
    }
    Ok(())
}
