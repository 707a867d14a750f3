#!/usr/bin/env bash
# Installs what deconfound needs and this machine lacks (Debian 12): MuJoCo 2.2.2 and
# libclang for the bindings, DejaVu for the plots' labels, and the packages a sourcing
# script lists in `extra_packages`. Already-installed packages are skipped. Sourced by
# run.sh and test.sh.
set -euo pipefail

packages=(libmujoco-dev libclang-dev fonts-dejavu-core "${extra_packages[@]}")
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if ((${#missing[@]})); then
  sudo=""
  if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
  echo "installing ${missing[*]} ..." >&2
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}" >&2
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "error: cargo not found: install a Rust toolchain (rustup) and rerun" >&2
  exit 1
fi
