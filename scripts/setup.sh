#!/usr/bin/env bash
# Makes a fresh Debian machine ready to build the stack: the Rust toolchain must be present;
# Clarabel's SDP solver links Debian's OpenBLAS (libopenblas-dev) and libgfortran-12-dev.
# Installs missing packages when it may (root, or passwordless sudo); otherwise prints the
# exact command to run and fails.
#
# `scripts/setup.sh robot` instead builds what a robot computer runs, and only that: the host
# agent (`fleet up --manifest M --host robotN`, the robot build of `fleet`: arm/disarm/estop,
# status, doctor too), the controller and the bridge, into target/release/. That build has no
# SDP design, no OpenBLAS and no rerun, so it needs no Debian package.
set -euo pipefail

if [ "${1:-}" = "robot" ]; then
  if ! command -v cargo >/dev/null 2>&1; then
    echo "setup: cargo is not on PATH; install the Rust toolchain (rustup) first" >&2
    exit 1
  fi
  cd "$(dirname "$0")/.."
  # One build of the three packages: features are unified among them only, so Clarabel comes
  # without its SDP cones and nothing links BLAS.
  exec cargo build --release --locked -p controller -p robot-bridge -p fleet \
    --no-default-features --features fleet/live
elif [ -n "${1:-}" ]; then
  echo "setup: unknown argument \`$1\` (none: the ground's packages; \`robot\`: build a robot computer's binaries)" >&2
  exit 2
fi

packages=(libopenblas-dev libgfortran-12-dev)
missing=()
for p in "${packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -gt 0 ]; then
  cmd="apt-get update && apt-get install -y --no-install-recommends ${missing[*]}"
  if [ "$(id -u)" -eq 0 ]; then
    echo "setup: installing ${missing[*]}" >&2
    sh -c "$cmd" >&2
  elif command -v sudo >/dev/null 2>&1 && sudo -n true 2>/dev/null; then
    echo "setup: installing ${missing[*]} with sudo" >&2
    sudo sh -c "$cmd" >&2
  else
    echo "setup: missing Debian packages: ${missing[*]}" >&2
    echo "setup: run this as root, then try again:" >&2
    echo "  sudo sh -c '$cmd'" >&2
    exit 1
  fi
  # A build made before the library was there has run controller/build.rs without it: this
  # makes Cargo run it again, so that the library is linked.
  touch "$(dirname "$0")/../controller/build.rs"
fi

if ! command -v cargo >/dev/null 2>&1; then
  echo "setup: cargo is not on PATH; install the Rust toolchain (rustup) first" >&2
  exit 1
fi
