"""Naive behavioural cloning in PyTorch on the harness's demonstrations, scored by the
harness's evaluation protocol.

A GRU policy reads the imitator's observations and its own previous actions and is fitted
to the expert's actions by maximum likelihood (a Gaussian with a learned standard
deviation), after the Rust `naive-bc` learner at the `cpu` preset: the same 800
demonstrations of each training seed, an embedding (linear, ELU, layer norm) of the
normalised observation and the previous action clipped to the action box, a GRU of 64, a
head on the GRU state and the embedding, 6000 gradient steps of 16 episodes, AdamW at 1e-3
with gradients clipped to norm 1. It then acts with the Gaussian's mean, as the benches
do, on the evaluation episodes, all in one batch.

    pip install ./python torch
    python python/examples/naive_bc.py --env ant-goal --seeds 0 1 2

It prints each seed's score and, over the seeds, the numbers of a bench summary's row
(`deconfound.pool_seeds`); compare them with `naive-bc` in `results/<env>/summary.md`.
"""

import argparse
import json
import sys
import time

import numpy as np
import torch
from torch import nn

import deconfound


class GruPolicy(nn.Module):
    """Embedding (linear, ELU, layer norm) of (observation, previous action) -> GRU -> MLP
    head on (GRU state, embedding) -> Gaussian mean; log std learned per action dimension."""

    def __init__(self, obs_dim, action_dim, embed=64, hidden=64, head=64):
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(obs_dim + action_dim, embed), nn.ELU(), nn.LayerNorm(embed))
        self.gru = nn.GRU(embed, hidden, batch_first=True)
        self.head = nn.Sequential(
            nn.Linear(hidden + embed, head), nn.ELU(), nn.LayerNorm(head), nn.Linear(head, action_dim)
        )
        self.log_std = nn.Parameter(torch.full((action_dim,), -0.5))

    def forward(self, obs, prev_actions, state=None):
        features = self.embed(torch.cat([obs, prev_actions.clamp(-1.0, 1.0)], dim=-1))
        out, state = self.gru(features, state)
        return self.head(torch.cat([out, features], dim=-1)), state


class Actor:
    """The trained policy as `evaluate` calls it: a batch of episodes in lockstep, with the
    GRU state and the previous actions kept per episode and cleared by `reset`."""

    def __init__(self, policy, mean, std, action_dim):
        self.policy, self.mean, self.std, self.action_dim = policy, mean, std, action_dim

    def reset(self, episodes=1):
        self.state = None
        self.prev = torch.zeros(episodes, 1, self.action_dim)

    @torch.no_grad()
    def __call__(self, obs):
        x = torch.as_tensor((obs - self.mean) / self.std, dtype=torch.float32)[:, None]
        action, self.state = self.policy(x, self.prev, self.state)
        self.prev = action  # the policy clips it when it reads it, as the env clips it
        return action[:, 0].double().numpy()


def train_and_evaluate(env, seed, steps):
    torch.manual_seed(seed)
    start = time.perf_counter()
    demos = deconfound.demonstrations(env, seed=seed)
    obs, actions = demos.observations, demos.actions
    mean, std = obs.reshape(-1, obs.shape[-1]).mean(0), obs.reshape(-1, obs.shape[-1]).std(0) + 1e-6
    x = torch.as_tensor((obs - mean) / std, dtype=torch.float32)
    # The expert's raw means: the env clips them into [-1, 1] when it steps.
    y = torch.as_tensor(actions.copy(), dtype=torch.float32)
    prev = torch.cat([torch.zeros_like(y[:, :1]), y[:, :-1]], dim=1)

    policy = GruPolicy(obs.shape[-1], actions.shape[-1])
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3, weight_decay=0.0)
    for step in range(steps):
        batch = torch.randint(len(demos), (16,))
        mu, _ = policy(x[batch], prev[batch])
        loss = -torch.distributions.Normal(mu, policy.log_std.exp()).log_prob(y[batch]).sum(-1).mean()
        optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        optimizer.step()
        if step % 1000 == 0 or step == steps - 1:
            print(f"seed {seed} step {step:5d}  negative log-likelihood per step {loss.item():.3f}", flush=True)
    train_s = time.perf_counter() - start
    result = deconfound.evaluate(Actor(policy, mean, std, actions.shape[-1]), env, batched=True)
    result.update(training_seed=seed, grad_steps=steps, train_s=train_s)
    return result


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="ant-goal", choices=["ant-goal", "halfcheetah-speed"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds: demonstrations, init")
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--out", help="write every seed's evaluate() result and the pooled row here (JSON)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = []
    for seed in args.seeds:
        r = train_and_evaluate(args.env, seed, args.steps)
        results.append(r)
        print(f"seed {seed}: normalised {r['normalized']:.3f} {r['ci95']}, mean return {r['mean_return']:.1f}, "
              f"{r['metric_name']} {r['mean_metric']:.3f}, trained in {r['train_s']:.0f} s", flush=True)
    pooled = deconfound.pool_seeds(results)
    keep = ["env", "preset", "training_seeds", "episodes", "mean_return", "sem_return", "normalized", "ci95", "iqm"]
    print(json.dumps({k: pooled[k] for k in keep} | {"commit": results[0]["commit"]}, indent=1))
    if args.out:
        with open(args.out, "w") as f:
            json.dump({"command": " ".join(["python", *sys.argv]), "seeds": results, "pooled": pooled}, f, indent=1)


if __name__ == "__main__":
    main()
