"""The Python package against the harness: Gymnasium's checks, bit-for-bit equality with
`deconfound rollout`, the committed summaries' references, the demonstrations, and errors.

`DECONFOUND_BIN` names the command-line binary (`./scripts/test.sh` sets it); the tests
that compare with it need it.
"""

import json
import os
import subprocess
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import deconfound

ROOT = Path(__file__).resolve().parents[2]
ROBOTS = ["ant-goal", "halfcheetah-speed"]
# rollout's seed of a policy's own stream (src/commands/rollout.rs, `policy_seed`).
POLICY_SEED_MASK = 0x9E37_79B9_7F4A_7C15


def rollout(env, seed, episodes, horizon):
    binary = os.environ.get("DECONFOUND_BIN", str(ROOT / "target/release/deconfound"))
    if not Path(binary).exists():
        pytest.fail(f"{binary} is missing: build it with `cargo build --release` or set DECONFOUND_BIN")
    out = subprocess.run(
        [binary, "rollout", "--env", env, "--policy", "expert", "--seed", str(seed),
         "--episodes", str(episodes), "--horizon", str(horizon), "--json"],
        check=True, capture_output=True, text=True,
    )
    return json.loads(out.stdout)["episodes"]


def summary(env):
    return json.loads((ROOT / "results" / env / "summary.json").read_text())


def same_float(a, b):
    return (np.isnan(a) and np.isnan(b)) or a == b


@pytest.mark.parametrize("env_id", list(deconfound.ENV_IDS))
def test_every_id_is_registered_and_passes_gymnasiums_checker(env_id):
    env = gym.make(env_id)
    check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert obs.shape == env.observation_space.shape and obs.dtype == np.float64
    assert set(info) >= {"theta", "expert_observation"}
    vec = gym.make_vec(env_id, num_envs=3)
    assert isinstance(vec, deconfound.ConfoundedVectorEnv)
    assert vec.observation_space.shape == (3,) + env.observation_space.shape
    env.close()
    vec.close()


def test_the_env_options_are_keyword_arguments():
    env = gym.make("deconfound/HalfCheetahSpeed-v0", horizon=7, indicator_noise=0.5)
    assert env.unwrapped.env_spec["indicator_noise"] == 0.5
    env.reset(seed=0)
    steps = 0
    truncated = False
    while not truncated:
        _, _, terminated, truncated, info = env.step(env.action_space.sample())
        assert not terminated
        steps += 1
    assert steps == 7 and "metric" in info
    ant = gym.make("deconfound/AntGoal-v0", indicator="polar")
    assert ant.unwrapped.env_spec["indicator"] == "polar"


@pytest.mark.parametrize("env", ROBOTS + ["bandit"])
def test_a_python_episode_equals_the_command_lines_rollout_bit_for_bit(env):
    horizon, seed = 40, 17
    # Episode by episode: the robots' experts then act on one row at a time on both sides
    # (a matrix product of another batch size may round differently).
    expected = [rollout(env, seed + k, 1, horizon)[0] for k in range(2)]
    single = gym.make(deconfound.ENV_IDS_BY_NAME[env], horizon=horizon).unwrapped
    for k, episode in enumerate(expected):
        # The bandit's expert samples from the stream rollout gives each episode.
        expert = deconfound.expert(env, seed=(seed + k) ^ POLICY_SEED_MASK)
        obs, info = single.reset(seed=seed + k)
        assert info["episode_seed"] == seed + k == episode["seed"]
        ret, truncated, length = 0.0, False, 0
        while not truncated:
            obs, reward, _, truncated, info = single.step(expert(info["expert_observation"]))
            ret += reward
            length += 1
        assert ret == episode["return"], (env, k)
        assert length == episode["length"]
        assert same_float(info["metric"], episode["metric"])


def test_unseeded_resets_follow_gymnasiums_generator_and_never_repeat_across_workers():
    a, b = deconfound.ConfoundedEnv("bandit"), deconfound.ConfoundedEnv("bandit")
    first = [a.reset(seed=3)[1]["episode_seed"]] + [a.reset()[1]["episode_seed"] for _ in range(3)]
    again = [b.reset(seed=3)[1]["episode_seed"]] + [b.reset()[1]["episode_seed"] for _ in range(3)]
    assert first == again and len(set(first)) == 4
    # Gymnasium's own vectorisation seeds its workers s + i, then resets them unseeded.
    sync = gym.make_vec("deconfound/Bandit-v0", num_envs=3, vectorization_mode="sync", horizon=2)
    _, info = sync.reset(seed=0)
    seen = list(info["episode_seed"])
    for _ in range(6):
        _, _, _, _, info = sync.step(np.zeros(3, dtype=np.int64))
        seen += list(info["episode_seed"])
    assert len(set(seen)) == 9, seen  # three episodes per worker, none shared


def test_the_vector_env_refuses_a_bad_row_without_stepping_any_env():
    vec = deconfound.ConfoundedVectorEnv("halfcheetah-speed", 2, horizon=3)
    obs, info = vec.reset(seed=0)
    assert list(info["episode_seed"]) == [0, 1]
    bad = np.zeros((2, 6))
    bad[1, 0] = np.inf
    with pytest.raises(deconfound.Error, match="env 1: action entry 0 is inf"):
        vec.step(bad)
    for _ in range(3):
        _, _, _, truncated, _ = vec.step(np.zeros((2, 6)))
    assert truncated.all()  # still in lockstep: both ended at the horizon
    vec.step(np.zeros((2, 6)))  # the autoreset takes seeds 2, 3
    _, info = vec.reset()  # a reset without a seed goes on from there
    assert list(info["episode_seed"]) == [4, 5]


@pytest.mark.parametrize("env", ROBOTS)
def test_the_vector_env_steps_a_batch_as_rollout_does_and_resets_on_the_next_step(env):
    horizon, seed, n = 30, 5, 4
    expected = rollout(env, seed, n, horizon)
    vec = deconfound.ConfoundedVectorEnv(env, n, horizon=horizon)
    expert = deconfound.expert(env)
    obs, info = vec.reset(seed=seed)
    returns = np.zeros(n)
    for t in range(horizon):
        obs, rewards, terminated, truncated, info = vec.step(expert(info["expert_observation"]))
        returns += rewards
        assert not terminated.any() and truncated.all() == (t == horizon - 1)
    assert returns.tolist() == [e["return"] for e in expected]
    assert [same_float(a, e["metric"]) for a, e in zip(info["metric"], expected)] == [True] * n
    # Next-step autoreset: the episodes of seeds seed + n, … start, whatever the actions.
    obs, rewards, terminated, truncated, info = vec.step(np.full(vec.action_space.shape, np.nan))
    assert not truncated.any() and (rewards == 0).all()
    single = deconfound.ConfoundedEnv(env, horizon=horizon)
    for i in range(n):
        first, _ = single.reset(seed=seed + n + i)
        assert (obs[i] == first).all()
    obs[0, 0] = 1.0  # arrays handed out are the caller's to change
    vec.close()


@pytest.mark.parametrize("env", ROBOTS)
def test_evaluate_recovers_the_committed_summarys_expert_and_random_returns(env):
    committed = summary(env)
    expert = deconfound.evaluate(deconfound.expert(env), env, "cpu", batched=True, observation="expert")
    assert expert["episodes"] == committed["eval_episodes"] and expert["horizon"] == committed["horizon"]
    # The random policy's reference runs no network: it is the summary's to the last bit.
    # The expert's is too on the machine kind that wrote the summary; another CPU's matrix
    # kernels round differently (docs/design.md §2), hence the 0.5%.
    assert expert["random_return"] == committed["random_return"]
    assert abs(expert["expert_return"] / committed["expert_return"] - 1) < 0.005
    assert abs(expert["mean_return"] / committed["expert_return"] - 1) < 0.005
    assert abs(expert["normalized"] - 1) < 0.005
    lo, hi = expert["ci95"]
    assert lo < expert["normalized"] < hi
    assert expert["observation"] == "expert"

    rng = np.random.default_rng(0)
    space = gym.make(deconfound.ENV_IDS_BY_NAME[env]).action_space
    random = deconfound.evaluate(lambda obs: rng.uniform(space.low, space.high), env, "cpu")
    returns = np.array(random["episode_returns"])
    sem = returns.std(ddof=1) / np.sqrt(len(returns))
    assert abs(random["mean_return"] - committed["random_return"]) < 4 * sem
    assert random["ci95"][0] < 0 < random["ci95"][1] or abs(random["normalized"]) < 0.05


def test_evaluate_resets_a_recurrent_policy_before_every_episode():
    class CountingPolicy:
        def __init__(self):
            self.resets, self.steps_since_reset, self.longest = 0, 0, 0

        def reset(self):
            self.resets += 1
            self.steps_since_reset = 0

        def __call__(self, obs):
            self.steps_since_reset += 1
            self.longest = max(self.longest, self.steps_since_reset)
            return 0

    policy = CountingPolicy()
    result = deconfound.evaluate(policy, "bandit", "smoke")
    assert result["episodes"] == policy.resets == len(result["episode_returns"])
    assert policy.longest == result["horizon"]
    # Always pulling arm 0 is right in a fifth of the episodes: between random and expert.
    assert -0.2 < result["normalized"] < 0.5
    # A table's row pools training seeds; one seed pooled is that seed's evaluation.
    one = deconfound.pool_seeds([result])
    assert (one["normalized"], one["ci95"], one["iqm"]) == (result["normalized"], result["ci95"], result["iqm"])
    rng = np.random.default_rng(1)
    other = deconfound.evaluate(lambda obs: int(rng.integers(5)), "bandit", "smoke")
    both = deconfound.pool_seeds([result, other])
    assert both["training_seeds"] == 2 and both["ci95"][0] <= both["normalized"] <= both["ci95"][1]
    assert both["mean_return"] == (result["mean_return"] + other["mean_return"]) / 2
    with pytest.raises(deconfound.Error, match="differ in preset"):
        deconfound.pool_seeds([result, deconfound.evaluate(policy, "bandit", "cpu")])


def test_demonstrations_are_the_learners_episodes_and_replay_in_the_env():
    demos = deconfound.demonstrations("halfcheetah-speed", n=2, seed=4, preset="smoke")
    more = deconfound.demonstrations("halfcheetah-speed", n=3, seed=4, preset="smoke")
    assert len(demos) == 2 and (more.observations[:2] == demos.observations).all()
    assert demos.observations.shape == (2, 30, 18) and demos.actions.shape == (2, 30, 6)
    env = deconfound.ConfoundedEnv("halfcheetah-speed", horizon=30)
    for i in range(2):
        obs, info = env.reset(seed=int(demos.seeds[i]))
        assert (info["theta"] == demos.theta[i]).all()
        for t in range(30):
            assert (obs == demos.observations[i, t]).all()
            obs, *_ = env.step(demos.actions[i, t])
        assert (obs == demos.last_observations[i]).all()
    assert (demos.next_observations[:, -1] == demos.last_observations).all()
    bandit = deconfound.demonstrations("bandit", n=5, preset="smoke")
    assert bandit.actions.dtype == np.int64 and bandit.theta.shape == (5, 5)


def test_errors_reach_python_as_one_line_exceptions():
    env = deconfound.ConfoundedEnv("halfcheetah-speed")
    env.reset(seed=0)
    cases = {
        "NaN": lambda: env.step(np.array([np.nan, 0, 0, 0, 0, 0])),
        "shape": lambda: env.step(np.zeros(5)),
        "unknown environment": lambda: deconfound.ConfoundedEnv("hopper"),
        "unknown preset": lambda: deconfound.evaluate(lambda o: o, "bandit", "fast"),
        "indicator": lambda: deconfound.ConfoundedEnv("bandit", indicator="polar"),
        "arm": lambda: deconfound.ConfoundedEnv("bandit").step(7),
        "expert observations": lambda: deconfound.expert("ant-goal")(np.zeros(3)),
        "horizon": lambda: deconfound.ConfoundedEnv("ant-goal", horizon=0),
        "reset": lambda: deconfound.ConfoundedVectorEnv("ant-goal", 2).step(np.zeros((2, 8))),
        "bool horizon": lambda: deconfound.ConfoundedEnv("bandit", horizon=True),
        "negative horizon": lambda: deconfound.ConfoundedEnv("bandit", horizon=-1),
        "huge arm": lambda: deconfound.ConfoundedEnv("bandit").step(2**63),
        "string action": lambda: env.step(np.array(["1"] * 6)),
        "None action": lambda: env.step(None),
        "negative seed": lambda: env.reset(seed=-1),
        "num_envs": lambda: deconfound.ConfoundedVectorEnv("bandit", -1),
        "demonstrations n": lambda: deconfound.demonstrations("bandit", n=True),
        "demonstrations memory": lambda: deconfound.demonstrations("ant-goal", n=100_000),
        "preset type": lambda: deconfound.evaluate(lambda o: 0, "bandit", None),
        "batched": lambda: deconfound.evaluate(lambda o: 0, "bandit", "smoke", batched="no"),
        "bandit theta": lambda: deconfound.expert("bandit")(np.array([0, 1, 1, 0, 0, 0.0])),
    }
    for what, call in cases.items():
        with pytest.raises(deconfound.Error) as caught:
            call()
        message = str(caught.value)
        assert "\n" not in message and message, what
    assert "finite" in str(pytest.raises(deconfound.Error, cases["NaN"]).value)
    assert "GB" in str(pytest.raises(deconfound.Error, cases["demonstrations memory"]).value)
    # What evaluate reads is not the caller's to change.
    deconfound.protocol("bandit", "smoke")["expert_return"] = 0.0
    assert deconfound.protocol("bandit", "smoke")["expert_return"] == pytest.approx(55.0)
    env.close()
    with pytest.raises(deconfound.Error, match="closed"):
        env.step(np.zeros(6))
    with pytest.raises(gym.error.Error):
        gym.make("deconfound/Hopper-v0")
