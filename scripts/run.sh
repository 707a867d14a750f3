#!/usr/bin/env bash
# The main job: install what is missing, build, and run the default workload: the shipped
# halfcheetah-speed expert, then the bandit benchmark at the cpu preset (into runs/bandit;
# rerunning resumes it). Extra arguments go to the bench command.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/ensure-deps.sh
cargo build --release --locked
./target/release/deconfound envs
./target/release/deconfound rollout --env halfcheetah-speed --policy expert --episodes 4 --seed 0
./target/release/deconfound bench --env bandit --preset cpu --seeds 3 --out runs/bandit "$@"
