#!/usr/bin/env bash
# The main job: install what is missing, build, and run the default workload.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/ensure-deps.sh
cargo build --release --locked
./target/release/deconfound envs
./target/release/deconfound rollout --env halfcheetah-speed --policy random --episodes 4 --seed 0 "$@"
