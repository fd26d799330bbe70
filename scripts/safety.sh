#!/usr/bin/env bash
# Robots have bodies (docs/src/guide/bodies.md, "Robots have bodies"): the two robots that must pass each other
# (scenarios/swap.toml) with the safety filter on and off, and the Monte Carlo of the paper
# scenario and of a dense generated formation (16 robots on a ring) with the filter on and off:
# contacts, separation, convergence. Writes out/safety/ and docs/src/images/safety-on.svg,
# docs/src/images/safety-off.svg. Needs the release build (`cargo build --release -p fleet`); DRAWS and
# DENSE_DRAWS change the sizes (defaults: about 10 minutes on two cores).
set -euo pipefail
cd "$(dirname "$0")/.."
F=${FLEET:-target/release/fleet}
DRAWS=${DRAWS:-200}
DENSE_DRAWS=${DENSE_DRAWS:-100}
O=out/safety
mkdir -p "$O"
# The same scenario with the filter off: the paper's pure method.
off() {
    if grep -q '^filter = true' "$1"; then
        sed 's/^filter = true/filter = false/' "$1" > "$2"
    else
        cp "$1" "$2" && printf '\n[safety]\nfilter = false\n' >> "$2"
    fi
}
off scenarios/swap.toml "$O/swap-off.toml"
"$F" experiment scenarios/swap.toml --out "$O/swap-on" --quiet | tee "$O/swap-on.txt"
"$F" experiment "$O/swap-off.toml" --out "$O/swap-off" --quiet | tee "$O/swap-off.txt"
cp "$O/swap-on/fig12_bodies.svg" docs/src/images/safety-on.svg
cp "$O/swap-off/fig12_bodies.svg" docs/src/images/safety-off.svg
off scenarios/paper.toml "$O/paper-off.toml"
"$F" sweep scenarios/paper.toml --monte-carlo "$DRAWS" --seed 1 --methods ADRFC,CM4 --out "$O/mc-paper-on" --quiet
"$F" sweep "$O/paper-off.toml" --monte-carlo "$DRAWS" --seed 1 --methods ADRFC,CM4 --out "$O/mc-paper-off" --quiet
"$F" scenario circle --robots 16 --topology ring --seed 1 > "$O/circle-16.toml"
off "$O/circle-16.toml" "$O/circle-16-off.toml"
"$F" sweep "$O/circle-16.toml" --monte-carlo "$DENSE_DRAWS" --seed 1 --methods ADRFC,CM4 --out "$O/mc-dense-on" --quiet
"$F" sweep "$O/circle-16-off.toml" --monte-carlo "$DENSE_DRAWS" --seed 1 --methods ADRFC,CM4 --out "$O/mc-dense-off" --quiet
echo "wrote $O and docs/src/images/safety-on.svg, docs/src/images/safety-off.svg"
