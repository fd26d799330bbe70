#!/usr/bin/env bash
# Designs every generated circle scenario from 2 to 128 robots with each topology (docs/src/guide/scale.md,
# "Scale"): `scripts/design-all-sizes.sh [KERNEL]`, KERNEL an OPENBLAS_CORETYPE (default: the
# CPU's). Needs the release binaries (`cargo build --release -p fleet -p design`). Prints each
# failure and the count; exit status 1 if any design fails.
set -uo pipefail
bin="${CARGO_TARGET_DIR:-target}/release"
kernel="${1:-}"
dir="$(mktemp -d)"
trap 'rm -rf "$dir"' EXIT
fail=0
total=0
for topology in line ring star complete; do
    for n in $(seq 2 128); do
        "$bin/fleet" scenario circle --robots "$n" --topology "$topology" > "$dir/s.toml"
        total=$((total + 1))
        if ! OPENBLAS_CORETYPE="$kernel" "$bin/design" "$dir/s.toml" --out "$dir/d" --quiet > "$dir/log" 2>&1; then
            echo "FAIL $topology $n: $(head -c 300 "$dir/log")"
            fail=$((fail + 1))
        fi
    done
    echo "$topology: done" >&2
done
echo "$total designs, $fail failures${kernel:+ (OPENBLAS_CORETYPE=$kernel)}"
[ "$fail" -eq 0 ]
