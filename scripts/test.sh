#!/usr/bin/env bash
# The whole regression suite: install what is missing, then every test of the workspace,
# built once with the same release profile as the binary. tests/slurm.rs brings up a
# single-node Slurm cluster (scripts/slurm-cluster.sh), hence Slurm and munge.
set -euo pipefail
cd "$(dirname "$0")/.."
extra_packages=(slurm-wlm munge)
source scripts/ensure-deps.sh
cargo test --release --locked --workspace "$@"
