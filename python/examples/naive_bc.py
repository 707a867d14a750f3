"""Naive behavioural cloning in PyTorch on the harness's demonstrations, scored by the
harness's evaluation protocol.

A GRU policy reads the imitator's observations and its own previous actions and is fitted
to the expert's actions by maximum likelihood (a Gaussian with a learned standard
deviation), the recipe of the Rust `naive-bc` learner at the `cpu` preset: 800
demonstrations of training seed 0, 6000 gradient steps of 16 episodes, AdamW at 1e-3 with
gradients clipped to norm 1. It then acts with the Gaussian's mean on the 100 evaluation
episodes, all in one batch.

    pip install ./python torch
    python python/examples/naive_bc.py --env ant-goal

It prints the score as a bench summary reports it; compare it with `naive-bc` in
`results/<env>/summary.md` (the mean over three training seeds).
"""

import argparse
import json
import time

import numpy as np
import torch
from torch import nn

import deconfound


class GruPolicy(nn.Module):
    """Embedding (linear, ELU, layer norm) -> GRU -> MLP head -> Gaussian mean; log std
    learned per action dimension."""

    def __init__(self, obs_dim, action_dim, embed=64, hidden=64, head=64):
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(obs_dim + action_dim, embed), nn.ELU(), nn.LayerNorm(embed))
        self.gru = nn.GRU(embed, hidden, batch_first=True)
        self.head = nn.Sequential(nn.Linear(hidden, head), nn.ELU(), nn.LayerNorm(head), nn.Linear(head, action_dim))
        self.log_std = nn.Parameter(torch.full((action_dim,), -0.5))

    def forward(self, obs, prev_actions, state=None):
        out, state = self.gru(self.embed(torch.cat([obs, prev_actions], dim=-1)), state)
        return self.head(out), state


class Actor:
    """The trained policy as `evaluate` calls it: a batch of episodes in lockstep, with the
    GRU state and the previous actions kept per episode and cleared by `reset`."""

    def __init__(self, policy, mean, std, action_dim):
        self.policy, self.mean, self.std, self.action_dim = policy, mean, std, action_dim

    def reset(self, episodes):
        self.state = None
        self.prev = torch.zeros(episodes, 1, self.action_dim)

    @torch.no_grad()
    def __call__(self, obs):
        x = torch.as_tensor((obs - self.mean) / self.std, dtype=torch.float32)[:, None]
        action, self.state = self.policy(x, self.prev, self.state)
        self.prev = action
        return action[:, 0].double().numpy()


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--env", default="ant-goal", choices=["ant-goal", "halfcheetah-speed"])
    parser.add_argument("--seed", type=int, default=0, help="training seed: which demonstrations, which init")
    parser.add_argument("--steps", type=int, default=6000)
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    torch.set_num_threads(1)
    start = time.perf_counter()

    demos = deconfound.demonstrations(args.env, seed=args.seed)
    obs, actions = demos.observations, demos.actions
    mean, std = obs.reshape(-1, obs.shape[-1]).mean(0), obs.reshape(-1, obs.shape[-1]).std(0) + 1e-6
    x = torch.as_tensor((obs - mean) / std, dtype=torch.float32)
    y = torch.as_tensor(actions, dtype=torch.float32)
    prev = torch.cat([torch.zeros_like(y[:, :1]), y[:, :-1]], dim=1)

    policy = GruPolicy(obs.shape[-1], actions.shape[-1])
    optimizer = torch.optim.AdamW(policy.parameters(), lr=1e-3, weight_decay=0.0)
    for step in range(args.steps):
        batch = torch.randint(len(demos), (16,))
        mu, _ = policy(x[batch], prev[batch])
        loss = -torch.distributions.Normal(mu, policy.log_std.exp()).log_prob(y[batch]).sum(-1).mean()
        optimizer.zero_grad()
        loss.backward()
        nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        optimizer.step()
        if step % 1000 == 0 or step == args.steps - 1:
            print(f"step {step:5d}  negative log-likelihood per step {loss.item():.3f}", flush=True)
    train_s = time.perf_counter() - start

    result = deconfound.evaluate(Actor(policy, mean, std, actions.shape[-1]), args.env, batched=True)
    keep = ["env", "preset", "episodes", "mean_return", "normalized", "ci95", "iqm", "metric_name", "mean_metric"]
    summary = {k: result[k] for k in keep}
    summary.update(seed=args.seed, grad_steps=args.steps, train_s=round(train_s, 1), commit=result["commit"])
    print(json.dumps(summary, indent=1))


if __name__ == "__main__":
    main()
