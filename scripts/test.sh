#!/usr/bin/env bash
# The whole regression suite: install what is missing, then every test of the workspace,
# built once with the same release profile as the binary.
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/ensure-deps.sh
cargo test --release --locked --workspace "$@"
