"""Env steps per second of the package's vector envs against Gymnasium's own MuJoCo vector
envs (HalfCheetah-v5, Ant-v5), all in one run.

    pip install ./python "gymnasium[mujoco]"
    python python/benches/vector_env.py --json

Each configuration steps uniformly random actions (drawn before timing); the rounds
rotate through the configurations, and each reports its best round, so that a busy
moment of the machine costs every configuration alike. The Gymnasium envs run on the
`mujoco` package's own MuJoCo; the package's run natively on the system's MuJoCo 2.2.2.
"""

import argparse
import json
import os
import platform
import time

import gymnasium as gym
import mujoco
import numpy as np

import deconfound

PAIRS = {
    "halfcheetah": ("deconfound/HalfCheetahSpeed-v0", "HalfCheetah-v5"),
    "ant": ("deconfound/AntGoal-v0", "Ant-v5"),
}


def make(env_id, num_envs, mode):
    if env_id.startswith("deconfound/"):
        return gym.make_vec(env_id, num_envs=num_envs)
    return gym.make_vec(env_id, num_envs=num_envs, vectorization_mode=mode)


def one_round(env, actions, steps):
    start = time.perf_counter()
    for k in range(steps):
        env.step(actions[k % len(actions)])
    return env.num_envs * steps / (time.perf_counter() - start)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[16])
    parser.add_argument("--rounds", type=int, default=6)
    parser.add_argument("--steps", type=int, default=200, help="batch steps per round")
    parser.add_argument("--async", dest="with_async", action="store_true", help="also Gymnasium's AsyncVectorEnv")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()

    configs = []
    for robot, (ours, theirs) in PAIRS.items():
        for n in args.num_envs:
            modes = [("deconfound", ours, None), ("gymnasium-sync", theirs, "sync")]
            if args.with_async:
                modes.append(("gymnasium-async", theirs, "async"))
            for label, env_id, mode in modes:
                env = make(env_id, n, mode)
                env.reset(seed=0)
                rng = np.random.default_rng(0)
                space = env.action_space
                actions = [rng.uniform(space.low, space.high).astype(space.dtype) for _ in range(64)]
                configs.append({"robot": robot, "num_envs": n, "impl": label, "env": env_id,
                                "handle": env, "actions": actions, "rates": []})
    for _ in range(args.rounds):
        for c in configs:
            c["rates"].append(one_round(c["handle"], c["actions"], args.steps))
    rows = []
    for c in configs:
        c["handle"].close()
        rows.append({k: c[k] for k in ("robot", "num_envs", "impl", "env")} | {"env_steps_per_s": max(c["rates"])})
    for r in rows:
        sync = next(x for x in rows if x["robot"] == r["robot"] and x["num_envs"] == r["num_envs"]
                    and x["impl"] == "gymnasium-sync")
        r["vs_gymnasium_sync"] = r["env_steps_per_s"] / sync["env_steps_per_s"]
    out = {
        "rows": rows,
        "rounds": args.rounds,
        "batch_steps_per_round": args.steps,
        "cpus": os.cpu_count(),
        "machine": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "gymnasium": gym.__version__,
        "mujoco_python": mujoco.__version__,
        "deconfound_commit": deconfound.COMMIT,
    }
    if args.json:
        print(json.dumps(out, indent=1))
        return
    print(f"{'robot':12} {'envs':>5} {'implementation':16} {'env steps/s':>12} {'vs sync':>8}")
    for r in rows:
        print(f"{r['robot']:12} {r['num_envs']:>5} {r['impl']:16} {r['env_steps_per_s']:>12.0f} {r['vs_gymnasium_sync']:>8.2f}")


if __name__ == "__main__":
    main()
