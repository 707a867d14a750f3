#!/usr/bin/env bash
# The whole regression suite: install what is missing, then every test of the workspace,
# built once with the same release profile as the binary. tests/slurm.rs brings up a
# single-node Slurm cluster (scripts/slurm-cluster.sh), hence Slurm and munge. The tests
# that write recordings have `rerun rrd verify` check them: the CLI of the rerun-sdk wheel
# that matches the rerun crate, put in a throw-away virtual environment when PATH has
# none (without it, those checks are skipped with a warning). Last, the Python package's
# tests, in a virtual environment of their own.
set -euo pipefail
cd "$(dirname "$0")/.."
extra_packages=(slurm-wlm munge python3-venv)
source scripts/ensure-deps.sh
rerun_version=0.36.3
if ! rerun --version 2>/dev/null | grep -q "rerun-cli $rerun_version "; then
  venv=target/rerun-venv
  if [ ! -x "$venv/bin/rerun" ]; then
    echo "installing rerun-sdk==$rerun_version into $venv ..." >&2
    { python3 -m venv "$venv" && "$venv/bin/pip" install -q "rerun-sdk==$rerun_version" >&2; } ||
      echo "warning: no rerun CLI; the recordings' rrd verify checks are skipped" >&2
  fi
  export PATH="$PWD/$venv/bin:$PATH"
fi
cargo test --release --locked --workspace "$@"

# The Python package (python/): its wheel built and installed into a throw-away virtual
# environment, then its tests, which compare it with the binary the line above built.
pyenv=$(mktemp -d)
trap 'rm -rf "$pyenv"' EXIT
echo "building the Python package into $pyenv ..." >&2
python3 -m venv "$pyenv"
"$pyenv/bin/pip" install -q ./python "pytest>=7" >&2
DECONFOUND_BIN="$PWD/target/release/deconfound" "$pyenv/bin/python" -m pytest -q -p no:cacheprovider python/tests
