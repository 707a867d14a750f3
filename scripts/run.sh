#!/usr/bin/env bash
# The main job: install what is missing, build, and run the default benchmark: every
# learner, 3 seeds, cpu preset, on the three environments (into runs/<env>; rerunning
# resumes where it stopped). Extra arguments go to every bench command, e.g.
# `./scripts/run.sh --preset smoke` for a one-minute tour.
set -euo pipefail
cd "$(dirname "$0")/.."
extra_packages=(python3-venv) # for the Python package's virtual environment (docs/python.md)
source scripts/ensure-deps.sh
cargo build --release --locked
./target/release/deconfound envs
for env in bandit halfcheetah-speed ant-goal; do
  ./target/release/deconfound bench --env "$env" --seeds 3 --out "runs/$env" "$@"
done
