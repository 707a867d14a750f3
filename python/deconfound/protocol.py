"""The shipped experts, the learners' demonstrations and the benchmark's evaluation protocol."""

from __future__ import annotations

import copy
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from . import _checks, _native
from .envs import ConfoundedEnv, ConfoundedVectorEnv, env_name

STATISTICS = (
    "normalised score of an episode = (return - random) / (expert - random), with the random and "
    "expert references of the evaluation (robots: mean returns on the same evaluation seeds; "
    "bandit: exact expectations); ci95: for one training seed a Student t interval over the "
    "evaluation episodes, and for pool_seeds the interval of a bench summary: mean +- t * sqrt(V) "
    "with V the variance of the mean of the crossed design of training seeds x shared evaluation "
    "episodes (two-way ANOVA components, Satterthwaite's degrees of freedom); iqm: mean of the "
    "middle half of all episode scores"
)


class Expert:
    """The expert every learner of the harness imitates: the shipped PPO expert (robots,
    deterministic: the Gaussian's mean) or the bandit's known stochastic expert (pulls θ with
    probability 0.6, drawing from a generator seeded with ``seed``).

    Call it on an expert observation (``info["expert_observation"]``; privileged), one
    row or a batch of rows: it returns one action or a batch of actions.
    """

    def __init__(self, env: str, seed: int = 0):
        self.name = env_name(env)
        self._native = _native.Expert(self.name, _checks.integer("seed", seed, 0, _checks.SEED_MAX))
        spec = _native.Env(self.name).spec()
        self.expert_obs_dim = spec["expert_obs_dim"]
        self._discrete = spec["action"] == "discrete"
        self._action_dim = 1 if self._discrete else len(spec["low"])

    def __call__(self, expert_observation: Any):
        obs = _checks.numbers(f"{self.name}: the expert observation", expert_observation)
        single = obs.ndim == 1
        if obs.ndim not in (1, 2) or obs.shape[-1] != self.expert_obs_dim:
            raise _native.Error(
                f"{self.name}: the expert takes expert observations of {self.expert_obs_dim} values "
                f"(info['expert_observation']), one row or a batch of rows; got shape {obs.shape}"
            )
        rows = obs.reshape(-1, self.expert_obs_dim)
        theta = rows[:, 1:]
        if self._discrete and not (((theta == 0) | (theta == 1)).all() and (theta.sum(1) == 1).all()):
            raise _native.Error(f"{self.name}: an expert observation is the state, then θ one-hot over the arms")
        if rows.shape[0] == 0:
            return np.zeros(0, dtype=np.int64) if self._discrete else np.zeros((0, self._action_dim))
        raw = self._native.act(np.ascontiguousarray(rows, dtype="<f8").tobytes(), rows.shape[0])
        if self._discrete:
            actions = np.frombuffer(raw, dtype="<i8")
            return int(actions[0]) if single else actions
        actions = np.frombuffer(raw, dtype="<f8").reshape(rows.shape[0], -1)
        return actions[0] if single else actions

    def reset(self, num_envs: int | None = None) -> None:
        """The expert keeps no state between steps."""


def expert(env: str, seed: int = 0) -> Expert:
    """The shipped expert of ``env`` as a callable on expert observations."""
    return Expert(env, seed)


@dataclass(frozen=True)
class Demonstrations:
    """Expert episodes as the imitator sees them, with θ (privileged) beside them.

    ``observations[i, t]`` is the imitator observation episode ``i`` took action
    ``actions[i, t]`` in; ``last_observations[i]`` is the one after its last action;
    ``theta[i]`` its hidden variable; ``seeds[i]`` the env seed that replays it
    (``ConfoundedEnv.reset(seed=...)`` and the same actions give the same observations).
    """

    env: str
    preset: str
    seed: int
    observations: np.ndarray
    actions: np.ndarray
    last_observations: np.ndarray
    theta: np.ndarray
    seeds: np.ndarray

    def __len__(self) -> int:
        return len(self.seeds)

    @property
    def next_observations(self) -> np.ndarray:
        """``observations`` shifted by one step: the observation each action led to."""
        return np.concatenate([self.observations[:, 1:], self.last_observations[:, None]], axis=1)


def demonstrations(
    env: str,
    n: int | None = None,
    seed: int = 0,
    *,
    preset: str = "cpu",
    indicator_noise: float | None = None,
    indicator: str | None = None,
) -> Demonstrations:
    """The demonstrations a Rust learner of training seed ``seed`` learns from under
    ``preset`` (its count, its horizon): the first ``n`` of them where ``n`` is given."""
    name = env_name(env)
    raw = _native.demonstrations(
        name,
        _checks.text("preset", preset, PRESETS),
        _checks.integer("seed", seed, 0, _checks.SEED_MAX),
        _checks.optional_integer("n", n, 1, 100_000),
        _checks.optional_real("indicator_noise", indicator_noise),
        _checks.optional_text("indicator", indicator, "cartesian, polar"),
    )
    spec = raw["spec"]
    count, horizon, d = len(raw["seeds"]), raw["horizon"], spec["imitator_obs_dim"]
    if spec["action"] == "discrete":
        actions = np.frombuffer(raw["actions"], dtype="<i8").reshape(count, horizon)
    else:
        actions = np.frombuffer(raw["actions"], dtype="<f8").reshape(count, horizon, -1)
    return Demonstrations(
        env=name,
        preset=preset,
        seed=seed,
        observations=np.frombuffer(raw["observations"], dtype="<f8").reshape(count, horizon, d),
        actions=actions,
        last_observations=np.frombuffer(raw["last_observations"], dtype="<f8").reshape(count, d),
        theta=np.frombuffer(raw["theta"], dtype="<f8").reshape(count, spec["latent_dim"]),
        seeds=np.array(raw["seeds"], dtype=np.uint64),
    )


_PROTOCOLS: dict = {}
PRESETS = "paper, cpu, regress, smoke"


def protocol(env: str, preset: str = "cpu", *, indicator_noise=None, indicator=None) -> dict:
    """The evaluation of ``preset`` on ``env``: the evaluation seeds, the horizon, and the
    random and expert references on them (computed once per process)."""
    key = (
        env_name(env),
        _checks.text("preset", preset, PRESETS),
        _checks.optional_real("indicator_noise", indicator_noise),
        _checks.optional_text("indicator", indicator, "cartesian, polar"),
    )
    if key not in _PROTOCOLS:
        _PROTOCOLS[key] = _native.protocol(*key)
    return copy.deepcopy(_PROTOCOLS[key])


def _mean(values) -> float:
    """The mean as the Rust side takes it (summed left to right: Python's ``sum``
    compensates from 3.12 on and numpy's sums pairwise, either could differ in the last bits)."""
    return _native.mean_sem(list(values))[0]


def _normalized(returns, random: float, expert: float) -> list:
    """Each return as a normalised score: 0 is the random policy, 1 the expert."""
    return [(r - random) / (expert - random) for r in returns]


def _sequential(policy, env: ConfoundedEnv, seeds, observation: str):
    returns, metrics = [], []
    for seed in seeds:
        obs, info = env.reset(seed=seed)
        if hasattr(policy, "reset"):
            policy.reset()
        ret, truncated = 0.0, False
        while not truncated:
            action = policy(info["expert_observation"] if observation == "expert" else obs)
            obs, reward, _, truncated, info = env.step(action)
            ret += reward
        returns.append(ret)
        metrics.append(info["metric"])
    return returns, metrics


def _lockstep(policy, env: ConfoundedVectorEnv, first_seed: int, observation: str):
    obs, info = env.reset(seed=first_seed)
    if hasattr(policy, "reset"):
        policy.reset(env.num_envs)
    returns = np.zeros(env.num_envs)
    for _ in range(env.horizon):
        action = policy(info["expert_observation"] if observation == "expert" else obs)
        obs, rewards, _, _, info = env.step(action)
        returns += rewards
    return returns.tolist(), info["metric"].tolist()


def evaluate(
    policy: Callable,
    env: str,
    preset: str = "cpu",
    *,
    batched: bool = False,
    observation: str = "imitator",
    indicator_noise: float | None = None,
    indicator: str | None = None,
) -> dict:
    """Scores ``policy`` under the benchmark's protocol: the evaluation seeds, horizon and
    episode count of ``preset``, returns normalised by the random and expert references on
    the same seeds, and a t 95% interval over the episodes: the numbers a bench
    summary reports for one training seed.

    ``policy`` is called on each observation and returns an action; where it has a
    ``reset()`` method, that is called before every episode, so a recurrent policy keeps
    its state per episode. With ``batched=True`` the episodes run in lockstep in one
    vector env: ``policy`` gets all of them as a ``[episodes, obs_dim]`` array, returns
    ``[episodes, action_dim]`` actions (or ``[episodes]`` arms), and ``reset(episodes)`` is
    called once. ``observation="expert"`` hands it the expert observation instead, with θ:
    for experts and oracles only, never for an imitator's score.
    """
    if observation not in ("imitator", "expert"):
        raise _native.Error(f"observation {observation!r}: choose 'imitator' or 'expert'")
    batched = _checks.flag("batched", batched)
    if not callable(policy):
        raise _native.Error("policy must be callable: observation -> action")
    name = env_name(env)
    start = time.perf_counter()
    proto = protocol(name, preset, indicator_noise=indicator_noise, indicator=indicator)
    seeds, horizon = proto["seeds"], proto["horizon"]
    options = dict(horizon=horizon, indicator_noise=indicator_noise, indicator=indicator)
    if batched:
        vec = ConfoundedVectorEnv(name, len(seeds), **options)
        try:
            returns, metrics = _lockstep(policy, vec, seeds[0], observation)
        finally:
            vec.close()
    else:
        single = ConfoundedEnv(name, **options)
        try:
            returns, metrics = _sequential(policy, single, seeds, observation)
        finally:
            single.close()
    random, expert_ret = proto["random_return"], proto["expert_return"]
    mean, ci95, iqm = _native.score([_normalized(returns, random, expert_ret)])
    spec = proto["spec"]
    return {
        "env": name,
        "preset": preset,
        "episodes": len(seeds),
        "seeds": [seeds[0], seeds[-1]],
        "horizon": horizon,
        "observation": observation,
        "env_options": {"indicator_noise": spec["indicator_noise"], "indicator": spec["indicator"]},
        "mean_return": _mean(returns),
        "normalized": mean,
        "ci95": list(ci95),
        "iqm": iqm,
        "metric_name": spec["metric_name"],
        "mean_metric": _mean(metrics),
        "random_return": random,
        "expert_return": expert_ret,
        "expert_metric": proto["expert_metric"],
        "episode_returns": returns,
        "episode_metrics": metrics,
        "statistics": STATISTICS,
        "commit": _native.COMMIT,
        "wall_s": time.perf_counter() - start,
    }


def pool_seeds(results: list) -> dict:
    """The statistics a bench summary reports for one learner, from ``evaluate`` results of
    its training seeds (same env, preset, options and observation): the mean normalised
    score over every (seed, episode), its 95% interval for seeds crossed with the shared
    evaluation episodes (as a bench summary computes it), the interquartile mean of the
    pooled scores, and the mean return with its standard error over seeds. This, not one
    ``evaluate``, is what a table's row is: set a new method's ``pool_seeds`` of ten seeds
    beside it, as the tables have (below 5 its interval knows little of the spread between
    training runs)."""
    if not isinstance(results, (list, tuple)) or not results or not all(isinstance(r, dict) for r in results):
        raise _native.Error("pool_seeds takes a list of evaluate() results, one per training seed")
    keys = ("env", "preset", "episodes", "horizon", "observation", "env_options", "seeds")
    first = results[0]
    for r in results[1:]:
        differ = [k for k in keys if r.get(k) != first.get(k)]
        if differ:
            raise _native.Error(f"pool_seeds: the results differ in {', '.join(differ)}; pool one evaluation only")
    random, expert_ret = first["random_return"], first["expert_return"]
    mean, ci95, iqm = _native.score([_normalized(r["episode_returns"], random, expert_ret) for r in results])
    m, sem = _native.mean_sem([r["mean_return"] for r in results])
    return {k: first[k] for k in keys} | {
        "training_seeds": len(results),
        "mean_return": m,
        "sem_return": sem,
        "normalized": mean,
        "ci95": list(ci95),
        "iqm": iqm,
        "random_return": random,
        "expert_return": expert_ret,
        "statistics": STATISTICS,
    }
