"""Gymnasium environments over the harness's native ones.

The observation an agent gets is the imitator's: the hidden θ is never part of it. θ and
the expert's observation are in ``info`` (``info["theta"]``, ``info["expert_observation"]``):
they are privileged, for oracles, experts and evaluation, never for an imitator.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from . import _checks, _native

# Gymnasium id -> the harness's name (as in `deconfound envs` and every result).
ENV_IDS = {
    "deconfound/HalfCheetahSpeed-v0": "halfcheetah-speed",
    "deconfound/AntGoal-v0": "ant-goal",
    "deconfound/Bandit-v0": "bandit",
}

ENV_IDS_BY_NAME = {name: env_id for env_id, name in ENV_IDS.items()}


def env_name(env: str) -> str:
    """The harness's name of ``env``, given as that name or as a Gymnasium id."""
    if not isinstance(env, str):
        env = repr(env)
    if env in ENV_IDS.values():
        return env
    if env in ENV_IDS:
        return ENV_IDS[env]
    known = ", ".join(list(ENV_IDS.values()) + list(ENV_IDS))
    raise _native.Error(f"unknown environment `{env}`; choose one of {known}")


def _action_space(spec: dict) -> spaces.Space:
    if spec["action"] == "discrete":
        return spaces.Discrete(spec["n"])
    return spaces.Box(np.array(spec["low"]), np.array(spec["high"]), dtype=np.float64)


def _observation_space(spec: dict) -> spaces.Box:
    return spaces.Box(-np.inf, np.inf, (spec["imitator_obs_dim"],), dtype=np.float64)


def _box_action(action: Any, shape: tuple, name: str) -> np.ndarray:
    """``action`` as float64 of ``shape``, or a one-line error saying what was wrong.
    Entries outside the action box are clipped into it, as on the command line."""
    a = _checks.numbers(f"{name}: the action", action)
    if a.shape != shape:
        raise _native.Error(f"{name}: the action has shape {a.shape}; it takes shape {shape}")
    return a


def _arms(action: Any, shape: tuple, arms: int, name: str) -> np.ndarray:
    """Integer arms of ``shape`` (``()``: one arm), each in ``0..arms``."""
    a = np.asarray(action)
    if a.shape != shape or a.dtype.kind not in "iu":
        raise _native.Error(f"{name}: the action must be integer arms of shape {shape}, got {action!r}")
    bad = [int(x) for x in a.ravel() if not 0 <= int(x) < arms]
    if bad:
        raise _native.Error(f"arm {bad[0]} does not exist: {name} has arms 0..{arms}")
    return a.astype("<i8")


def _no_render(render_mode) -> None:
    if render_mode is not None:
        raise _native.Error(
            f"render_mode {render_mode!r}: these environments do not render; record with `deconfound rollout --record`"
        )


def _options(horizon, indicator_noise, indicator) -> tuple:
    return (
        _checks.optional_integer("horizon", horizon, 1, 2**63 - 1),
        _checks.optional_real("indicator_noise", indicator_noise),
        _checks.optional_text("indicator", indicator, "cartesian, polar"),
    )


class ConfoundedEnv(gym.Env):
    """One confounded environment (``halfcheetah-speed``, ``ant-goal`` or ``bandit``).

    ``reset(seed=s)`` starts the very episode the command line's
    ``deconfound rollout --seed s`` starts. A reset without a seed draws the episode's
    seed from ``np_random`` (seeded by the last seeded reset), as Gymnasium's envs do, so
    that workers a vector env seeds ``s + i`` never share episodes; ``info["episode_seed"]``
    says which it took. Entries of an action outside the box are clipped into it, as on the
    command line. Episodes end by truncation at the horizon; these tasks never terminate.
    The last step's ``info["metric"]`` is the episode's task metric
    (``env_spec["metric_name"]``).
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        env: str,
        *,
        horizon: int | None = None,
        indicator_noise: float | None = None,
        indicator: str | None = None,
        render_mode: str | None = None,
    ):
        _no_render(render_mode)
        self.name = env_name(env)
        self._env = _native.Env(self.name, *_options(horizon, indicator_noise, indicator))
        self.env_spec = self._env.spec()
        self.observation_space = _observation_space(self.env_spec)
        self.action_space = _action_space(self.env_spec)
        self.horizon = self.env_spec["horizon"]
        self._discrete = self.env_spec["action"] == "discrete"
        self.episode_seed: int | None = None

    def _info(self, expert_obs, theta, t) -> dict:
        return {
            "theta": np.asarray(theta, dtype=np.float64),
            "expert_observation": np.asarray(expert_obs, dtype=np.float64),
            "t": t,
            "episode_seed": self.episode_seed,
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            seed = _checks.integer("seed", seed, 0, _checks.SEED_MAX)
        super().reset(seed=seed)
        if options:
            raise _native.Error(f"{self.name}: reset takes no options, got {sorted(options)}")
        self.episode_seed = seed if seed is not None else int(self.np_random.integers(0, 2**63))
        imitator, expert, theta = self._env.reset(self.episode_seed)
        self._theta = theta
        self._t = 0
        return np.asarray(imitator, dtype=np.float64), self._info(expert, theta, 0)

    def step(self, action):
        if self._discrete:
            out = self._env.step_arm(int(_arms(action, (), self.action_space.n, self.name)))
        else:
            a = _box_action(action, self.action_space.shape, self.name)
            out = self._env.step_box(a.tolist())
        imitator, expert, reward, done, metric = out
        self._t += 1
        info = self._info(expert, self._theta, self._t)
        if done:
            # The episode's task metric (`env_spec["metric_name"]`), as a rollout reports it.
            info["metric"] = metric
        return np.asarray(imitator, dtype=np.float64), reward, False, done, info

    def close(self):
        self._env.close()


class ConfoundedVectorEnv(VectorEnv):
    """``num_envs`` copies of one environment stepped together on the Rust side, on every
    core, with numpy arrays in and out. Autoreset is Gymnasium's next-step mode: the step
    after the episodes end starts new ones (its actions, which must still be well formed,
    are not applied; its rewards are 0).
    ``reset(seed=s)`` starts episodes ``s, s + 1, …, s + num_envs − 1``; each autoreset and
    each reset without a seed takes the next ``num_envs`` seeds. All episodes of a batch
    share their horizon, so they end together. ``info`` holds θ and the expert
    observations, batched (privileged), and each env's ``episode_seed``.
    """

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        env: str,
        num_envs: int = 1,
        *,
        horizon: int | None = None,
        indicator_noise: float | None = None,
        indicator: str | None = None,
        render_mode: str | None = None,
        max_episode_steps: int | None = None,
    ):
        _no_render(render_mode)
        if max_episode_steps is not None:
            raise _native.Error("max_episode_steps: these environments end at their horizon; pass horizon=")
        self.name = env_name(env)
        self.num_envs = _checks.integer("num_envs", num_envs, 1, 4096)
        self._env = _native.VecEnv(self.name, self.num_envs, *_options(horizon, indicator_noise, indicator))
        self.env_spec = self._env.spec()
        self.single_observation_space = _observation_space(self.env_spec)
        self.single_action_space = _action_space(self.env_spec)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self.horizon = self.env_spec["horizon"]
        self._discrete = self.env_spec["action"] == "discrete"
        self._seeded = False
        # Every env reports every key at every step: one read-only mask serves them all.
        self._all = np.ones(self.num_envs, dtype=bool)
        self._all.flags.writeable = False
        self._episode_seeds = (None, None)

    def _seeds_of(self, first_seed: int) -> np.ndarray:
        """The batch's episode seeds (read-only, made once per batch of episodes)."""
        if self._episode_seeds[0] != first_seed:
            seeds = np.arange(self.num_envs, dtype=np.uint64) + np.uint64(first_seed)
            seeds.flags.writeable = False
            self._episode_seeds = (first_seed, seeds)
        return self._episode_seeds[1]

    def _arrays(self, out):
        imitator, expert, theta, rewards, reset, ended, metrics, first_seed = out
        n, mask = self.num_envs, self._all
        obs = np.frombuffer(imitator, dtype="<f8").reshape(n, -1)
        info = {
            "theta": np.frombuffer(theta, dtype="<f8").reshape(n, -1),
            "_theta": mask,
            "expert_observation": np.frombuffer(expert, dtype="<f8").reshape(n, -1),
            "_expert_observation": mask,
            "episode_seed": self._seeds_of(first_seed),
            "_episode_seed": mask,
        }
        if ended:
            info["metric"] = np.frombuffer(metrics, dtype="<f8")
            info["_metric"] = mask
        return obs, np.frombuffer(rewards, dtype="<f8"), reset, ended, info

    def reset(self, *, seed: int | list | None = None, options: dict | None = None):
        if options:
            raise _native.Error(f"{self.name}: reset takes no options (every env resets), got {sorted(options)}")
        if isinstance(seed, (list, tuple, np.ndarray)):
            seeds = [_checks.integer("seed", s, 0, _checks.SEED_MAX) for s in np.ravel(np.asarray(seed, dtype=object))]
            if not seeds or seeds != list(range(seeds[0], seeds[0] + self.num_envs)):
                raise _native.Error(f"{self.name}: seeds must be {self.num_envs} consecutive integers, or one")
            seed = seeds[0]
        if seed is not None:
            seed = _checks.integer("seed", seed, 0, _checks.SEED_MAX - self.num_envs)
        super().reset(seed=seed)
        if seed is None and not self._seeded:
            seed = int(self.np_random.integers(0, 2**63))
        self._seeded = True
        obs, _, _, _, info = self._arrays(self._env.reset(seed))
        return obs, info

    def step(self, actions):
        if self._discrete:
            raw = _arms(actions, (self.num_envs,), self.single_action_space.n, self.name).tobytes()
        else:
            raw = _box_action(actions, self.action_space.shape, self.name).astype("<f8").tobytes()
        obs, rewards, reset, ended, info = self._arrays(self._env.step(raw))
        terminated = np.zeros(self.num_envs, dtype=bool)
        truncated = np.full(self.num_envs, ended and not reset, dtype=bool)
        return obs, rewards, terminated, truncated, info

    def close_extras(self, **kwargs):
        self._env.close()


def register() -> None:
    """Registers the three ids with Gymnasium (on ``import deconfound``)."""
    for env_id, name in ENV_IDS.items():
        if env_id in gym.registry:
            continue
        gym.register(
            id=env_id,
            entry_point=lambda name=name, **kwargs: ConfoundedEnv(name, **kwargs),
            vector_entry_point=lambda name=name, **kwargs: ConfoundedVectorEnv(name, **kwargs),
            disable_env_checker=False,
        )
