#!/usr/bin/env bash
# Installs what deconfound needs and this machine lacks (Debian 12): MuJoCo 2.2.2 and
# libclang for the bindings, DejaVu for the plots' labels, and the packages a sourcing
# script lists in `extra_packages`. Already-installed packages are skipped. Sourced by
# run.sh and test.sh.
set -euo pipefail

# shellcheck source=scripts/install-missing.sh
source "$(dirname "${BASH_SOURCE[0]}")/install-missing.sh"
install_missing libmujoco-dev libclang-dev fonts-dejavu-core "${extra_packages[@]}"

if ! command -v cargo >/dev/null 2>&1; then
  echo "error: cargo not found: install a Rust toolchain (rustup) and rerun" >&2
  exit 1
fi
