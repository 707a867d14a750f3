#!/usr/bin/env bash
# The recurrent imitator's gradient steps against PyTorch's, one thread each, in one run:
# ROUNDS alternating rounds of `deconfound perf` (imitator only) and the PyTorch reference
# (benches/recurrent_imitator_torch.py), then the median of the per-round ratios per preset.
# Needs a release build and `pip install torch`; PyTorch is not a dependency of the project.
# DECONFOUND_BIN=PATH times another build of the binary (an older commit's, to compare).
#   benches/compare_imitator.sh [ROUNDS] [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
seconds=${2:-10}
bin=${DECONFOUND_BIN:-./target/release/deconfound}
[ -x "$bin" ] || { echo "error: build first: cargo build --release" >&2; exit 1; }
python3 -c "import torch" 2>/dev/null || { echo "error: PyTorch is missing: pip install torch" >&2; exit 1; }
out=$(mktemp -d)
for r in $(seq 1 "$rounds"); do
  "$bin" perf --skip-ppo --skip-env --seconds "$seconds" --json > "$out/rust$r.json"
  python3 benches/recurrent_imitator_torch.py --seconds "$seconds" --json > "$out/torch$r.json"
done
python3 - "$out" "$rounds" <<'PY'
import json, statistics, sys
out, rounds = sys.argv[1], int(sys.argv[2])
rust = [json.load(open(f"{out}/rust{r}.json"))["imitator"] for r in range(1, rounds + 1)]
torch = [json.load(open(f"{out}/torch{r}.json"))["imitator"] for r in range(1, rounds + 1)]
print(f"torch {json.load(open(f'{out}/torch1.json'))['torch']}, one thread each, {rounds} rounds")
for preset in ("cpu", "paper"):
    r = [x[preset]["grad_steps_per_s"] for x in rust]
    t = [x[preset]["grad_steps_per_s"] for x in torch]
    ratios = [a / b for a, b in zip(r, t)]
    print(f"{preset:>5}: deconfound {statistics.median(r):.3f}, torch {statistics.median(t):.3f} gradient steps/s; "
          f"ratio median {statistics.median(ratios):.2f} (rounds: {', '.join(f'{x:.2f}' for x in ratios)})")
PY
