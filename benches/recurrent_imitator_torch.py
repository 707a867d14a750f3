"""PyTorch reference for `deconfound perf`'s recurrent-imitator measurement.

Times gradient steps of the same network and loss as the Rust imitator (see
`agents/src/recurrent.rs`): observation ⊕ previous action → Linear → ELU → LayerNorm →
GRU → MLP (Linear → ELU → LayerNorm per hidden layer) → Gaussian means with a learned
state-independent log-std; loss = mean negative log-likelihood of the taken actions over
a batch of whole episodes; Adam; global gradient-norm clipping at 1.

PyTorch is not a dependency of the project. To rerun the comparison:

    pip install torch
    python3 benches/recurrent_imitator_torch.py --seconds 20 --json
    ./target/release/deconfound perf --skip-ppo --env halfcheetah-speed --json

Both default to one thread (`--threads 1`; `deconfound perf` trains on one thread).
"""

import argparse
import json
import math
import time

import torch
from torch import nn

# (embed, gru, head, episodes, steps): the `cpu` and `paper` presets' halfcheetah-speed
# budgets, as `deconfound perf` measures them.
SIZES = {
    "cpu": (64, 64, [64], 16, 400),
    "paper": (128, 500, [128, 128], 16, 1000),
}
OBS, ACT = 18, 6


class Imitator(nn.Module):
    def __init__(self, embed, gru, head):
        super().__init__()
        self.embed = nn.Sequential(nn.Linear(OBS + ACT, embed), nn.ELU(), nn.LayerNorm(embed))
        self.gru = nn.GRU(embed, gru, batch_first=True)
        layers, width = [], gru
        for h in head:
            layers += [nn.Linear(width, h), nn.ELU(), nn.LayerNorm(h)]
            width = h
        layers.append(nn.Linear(width, ACT))
        self.head = nn.Sequential(*layers)
        self.log_std = nn.Parameter(torch.full((ACT,), -0.5))

    def nll(self, inputs, actions):
        h, _ = self.gru(self.embed(inputs))
        mean = self.head(h)
        z = (actions - mean) / self.log_std.exp()
        logp = -0.5 * z.pow(2).sum(-1) - self.log_std.sum() - 0.5 * ACT * math.log(2 * math.pi)
        return -logp.mean()


def measure(preset, seconds):
    embed, gru, head, episodes, steps = SIZES[preset]
    torch.manual_seed(0)
    model = Imitator(embed, gru, head)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    inputs = torch.rand(episodes, steps, OBS + ACT) * 2 - 1
    actions = torch.rand(episodes, steps, ACT) * 2 - 1

    def step():
        opt.zero_grad(set_to_none=True)
        loss = model.nll(inputs, actions)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()

    step()  # warm-up
    start, n = time.perf_counter(), 0
    while n == 0 or time.perf_counter() - start < seconds:
        step()
        n += 1
    return {
        "grad_steps_per_s": n / (time.perf_counter() - start),
        "grad_steps": n,
        "batch_episodes": episodes,
        "episode_length": steps,
        "gru": gru,
        "embed": embed,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seconds", type=float, default=10.0, help="time per preset")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--presets", default="cpu,paper")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    out = {
        "torch": torch.__version__,
        "threads": a.threads,
        "imitator": {name: measure(name, a.seconds) for name in a.presets.split(",")},
    }
    if a.json:
        print(json.dumps(out))
    else:
        for name, r in out["imitator"].items():
            print(f"{name}: {r['grad_steps_per_s']:.3f} gradient steps/s ({r['grad_steps']} steps)")


if __name__ == "__main__":
    main()
