"""deconfound: confounded imitation learning on MuJoCo, from Python.

- Gymnasium environments, registered on import: ``deconfound/HalfCheetahSpeed-v0``,
  ``deconfound/AntGoal-v0``, ``deconfound/Bandit-v0`` (``gymnasium.make`` and
  ``gymnasium.make_vec``; keyword arguments ``horizon=``, ``indicator_noise=``,
  ``indicator=``). θ and the expert observation are in ``info``: privileged.
- ``expert(env)``: the shipped expert, a callable on expert observations.
- ``demonstrations(env, n, seed)``: the demonstrations the Rust learners train on.
- ``evaluate(policy, env, preset="cpu")``: the benchmark's score of a policy on the
  evaluation seeds; ``pool_seeds`` of several training seeds' evaluations gives a row of
  the committed tables.

Every error of the harness is a ``deconfound.Error`` (a ``ValueError``) with a one-line
message.
"""

from ._native import COMMIT, Error
from .envs import ENV_IDS, ENV_IDS_BY_NAME, ConfoundedEnv, ConfoundedVectorEnv, env_name, register
from .protocol import STATISTICS, Demonstrations, Expert, demonstrations, evaluate, expert, pool_seeds, protocol

register()

__all__ = [
    "COMMIT",
    "ENV_IDS",
    "ENV_IDS_BY_NAME",
    "STATISTICS",
    "ConfoundedEnv",
    "ConfoundedVectorEnv",
    "Demonstrations",
    "Error",
    "Expert",
    "demonstrations",
    "env_name",
    "evaluate",
    "expert",
    "pool_seeds",
    "protocol",
]
