//! Named seed streams. A run has one seed; every random choice draws from a stream
//! derived from it here, so that each use is independent of the others and adding one
//! never shifts another. The numbers are part of every committed result: changing one
//! changes what is trained.
//!
//! Disjoint by construction: every imitation stream is `mix(mix(mix(run, IMITATION),
//! tag), index)` with a tag of its own ([`Tag`]), and the sub-streams of the learner's
//! training stream likewise, so no two streams of one run share a value (for a fixed
//! first argument `mix_seed` is a bijection of the second, and the other way round).
//! Evaluation seeds are small integers from `acting::eval`, far below any mixed value
//! one would meet by chance. A unit test draws the first seeds of every stream, the
//! expert's PPO streams and both evaluation sets, and finds no repeat. The PPO streams
//! keep the layout the shipped experts were trained with (changing it would make their
//! commands train other experts).

/// Splits a 64-bit seed into independent streams (SplitMix64 finaliser).
pub fn mix_seed(a: u64, b: u64) -> u64 {
    let mut z = a ^ b
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(0x632B_E59B_D9B4_E019);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The streams of an imitation run with seed `run` (`orchestration::learners::train`).
pub mod imitation {
    use super::mix_seed;

    /// Separates every imitation stream from the PPO streams, which mix the run seed
    /// with small integers.
    const IMITATION: u64 = 0x696d_6974_6174_6f72;

    /// One tag per stream; a new stream takes a new tag.
    #[derive(Clone, Copy)]
    enum Tag {
        DemoEpisodes = 1,
        Init = 2,
        Training = 3,
        DemoActions = 4,
        OwnEpisodes = 5,
        OwnActions = 6,
        Network = 7,
    }

    fn stream(parent: u64, tag: Tag) -> u64 {
        mix_seed(mix_seed(parent, IMITATION), tag as u64)
    }

    /// The env seed of demonstration `i` (none of them is an evaluation seed).
    pub fn demo_episode(run: u64, i: u64) -> u64 {
        mix_seed(stream(run, Tag::DemoEpisodes), i)
    }
    /// The initial weights of the imitator's networks.
    pub fn init(run: u64) -> u64 {
        stream(run, Tag::Init)
    }
    /// The learner's own stream: minibatches, its rollouts (see [`own_episode`]).
    pub fn training(run: u64) -> u64 {
        stream(run, Tag::Training)
    }
    /// The expert's action noise while it demonstrates.
    pub fn demo_actions(run: u64) -> u64 {
        stream(run, Tag::DemoActions)
    }
    /// The env seed of the learner's own rollout `index` (counted over all its
    /// iterations: `iteration × episodes_per_iteration + i`), from its training stream.
    pub fn own_episode(training: u64, index: u64) -> u64 {
        mix_seed(stream(training, Tag::OwnEpisodes), index)
    }
    /// The action noise of one iteration's own rollouts (the deconfounded imitator's).
    pub fn own_actions(training: u64, iteration: u64) -> u64 {
        mix_seed(stream(training, Tag::OwnActions), iteration)
    }
    /// A second network's weights from the imitator's `init` stream: GAIL's critic (1)
    /// and discriminator (2).
    pub fn network(init: u64, which: u64) -> u64 {
        mix_seed(stream(init, Tag::Network), which)
    }
}

/// The streams of a PPO expert run with seed `run`.
pub mod ppo {
    use super::mix_seed;

    /// The initial weights of actor and critic.
    pub fn init(run: u64) -> u64 {
        mix_seed(run, 1)
    }
    /// Action noise and minibatch order of iteration `iteration`.
    pub fn iteration(run: u64, iteration: u64) -> u64 {
        mix_seed(run, 1000 + iteration)
    }
    /// The env seed of episode `i` of iteration `iteration`.
    pub fn episode(run: u64, iteration: u64, i: u64) -> u64 {
        mix_seed(mix_seed(run, iteration), i)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// Every stream's first seeds for training runs 0–19 (the expert's PPO run 0 over
    /// more iterations than any shipped expert trained), the evaluation and validation
    /// seeds: no value may serve two uses.
    #[test]
    fn no_two_streams_share_a_seed() {
        let mut seen: HashMap<u64, String> = HashMap::new();
        let mut add = |value: u64, what: String| {
            if let Some(other) = seen.insert(value, what.clone()) {
                panic!("{what} and {other} are the same seed {value}");
            }
        };
        for i in 0..crate::acting::eval::MAX_EVAL_EPISODES as u64 {
            add(crate::acting::eval::EvalSet::Report.seed(i), format!("evaluation {i}"));
            add(
                crate::acting::eval::EvalSet::Validation.seed(i),
                format!("validation {i}"),
            );
        }
        for run in 0..20 {
            let (init, training) = (imitation::init(run), imitation::training(run));
            add(init, format!("run {run} init"));
            add(training, format!("run {run} training"));
            add(imitation::demo_actions(run), format!("run {run} demo actions"));
            for i in 0..4000 {
                add(imitation::demo_episode(run, i), format!("run {run} demo {i}"));
            }
            for i in 0..5000 {
                add(
                    imitation::own_episode(training, i),
                    format!("run {run} own episode {i}"),
                );
            }
            for i in 0..300 {
                add(
                    imitation::own_actions(training, i),
                    format!("run {run} own actions {i}"),
                );
            }
            for which in 1..3 {
                add(imitation::network(init, which), format!("run {run} network {which}"));
            }
        }
        for run in 0..2 {
            add(ppo::init(run), format!("ppo {run} init"));
            for it in 0..13_000 {
                add(ppo::iteration(run, it), format!("ppo {run} iteration {it}"));
                for i in 0..16 {
                    add(
                        ppo::episode(run, it, i),
                        format!("ppo {run} iteration {it} episode {i}"),
                    );
                }
            }
        }
    }
}
