#!/usr/bin/env bash
# Makes a fresh Debian machine ready to build the stack: the Rust toolchain must be present;
# Clarabel's SDP solver links Debian's OpenBLAS (libopenblas-dev) and libgfortran-12-dev.
# Installs missing packages when it may (root, or passwordless sudo); otherwise prints the
# exact command to run and fails.
set -euo pipefail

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
