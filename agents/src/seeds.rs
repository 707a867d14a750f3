//! Named seed streams. A run has one seed; every random choice draws from a stream
//! derived from it here, so that each use is independent of the others and adding one
//! never shifts another. The numbers are part of every committed result: changing one
//! changes what is trained.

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

    /// The env seed of demonstration `i` (none of them is an evaluation seed).
    pub fn demo_episode(run: u64, i: u64) -> u64 {
        mix_seed(mix_seed(run, 11), i)
    }
    /// The initial weights of the imitator's networks.
    pub fn init(run: u64) -> u64 {
        mix_seed(run, 12)
    }
    /// The learner's own stream: minibatches, its rollouts (see [`own_episode`]).
    pub fn training(run: u64) -> u64 {
        mix_seed(run, 13)
    }
    /// The expert's action noise while it demonstrates.
    pub fn demo_actions(run: u64) -> u64 {
        mix_seed(run, 14)
    }
    /// The env seed of the learner's own rollout `index` (counted over all its
    /// iterations: `iteration × episodes_per_iteration + i`), from its training stream.
    pub fn own_episode(training: u64, index: u64) -> u64 {
        mix_seed(training, index)
    }
    /// The action noise of one iteration's own rollouts (the deconfounded imitator's).
    /// It shares the numbers of [`own_episode`]; the two feed different generators.
    pub fn own_actions(training: u64, iteration: u64) -> u64 {
        mix_seed(training, iteration)
    }
    /// A second network's weights from the imitator's `init` stream: GAIL's critic (1)
    /// and discriminator (2).
    pub fn network(init: u64, which: u64) -> u64 {
        mix_seed(init, which)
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
