#!/usr/bin/env bash
# The Monte Carlo of the paper scenario (docs/src/results/monte-carlo.md, "Monte Carlo"): 1000 draws of seed 1 for ADRFC,
# CM4 and CM1 in both studies (start offsets; varied disturbances), and 200 draws of every
# method, with docs/src/images/monte_carlo.svg. Needs the release build (`cargo build --release -p
# fleet`); about 20 minutes on two cores. DRAWS and ALL_DRAWS change the sizes.
set -euo pipefail
cd "$(dirname "$0")/.."
F=${FLEET:-target/release/fleet}
DRAWS=${DRAWS:-1000}
ALL_DRAWS=${ALL_DRAWS:-200}
"$F" sweep scenarios/paper.toml --monte-carlo "$DRAWS" --seed 1 --methods ADRFC,CM4,CM1 --out out/monte-carlo-1000
"$F" sweep scenarios/paper.toml --monte-carlo "$DRAWS" --seed 1 --methods ADRFC,CM4,CM1 --vary-disturbances --out out/monte-carlo-1000-vary
"$F" sweep scenarios/paper.toml --monte-carlo "$ALL_DRAWS" --seed 1 --out out/monte-carlo
"$F" sweep scenarios/paper.toml --monte-carlo "$ALL_DRAWS" --seed 1 --vary-disturbances --out out/monte-carlo-vary
cp out/monte-carlo/monte_carlo.svg docs/src/images/monte_carlo.svg
