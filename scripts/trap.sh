#!/usr/bin/env bash
# The fallback trap (docs/src/results/trap.md, "The fallback trap"): a trapped draw taken apart, the printed
# scenario against the corrected one (docs/src/images/trap.svg), and the Monte Carlo of the printed
# scenario with one suspect changed at a time (out/trap/variants.md). Needs the release build
# (`cargo build --release --workspace`); about 20 minutes on two cores.
# `scripts/trap.sh --table-only` rebuilds out/trap/variants.md from the last run's outputs.
set -euo pipefail
cd "$(dirname "$0")/.."
TABLE_ONLY=false
[ "${1:-}" = "--table-only" ] && TABLE_ONLY=true
F=${FLEET:-target/release/fleet}
OUT=${OUT:-out/trap}
DRAWS=${DRAWS:-200}
P=scenarios/paper-as-printed.toml
V="$OUT/variants"
mkdir -p "$V" docs

# The trapped draw: draw 5 of seed 1, the printed box against the corrected one.
"$F" anatomy "$P" --draw 5 --seed 1 --against scenarios/paper.toml --out "$OUT/anatomy"
cp "$OUT/anatomy/anatomy.svg" docs/src/images/trap.svg

# One change each from the printed scenario.
cp "$P" "$V/printed.toml"
sed 's/^u_e_min = .*/u_e_min = ["4*pi\/25 - 0.7", -0.4743]/' "$P" > "$V/box.toml"
sed 's/^mu = 0.5/mu = 0.0/' "$P" > "$V/mu0.toml"
sed 's/^terminal_set_f_hat_margin = 0.3/terminal_set_f_hat_margin = 0.0/' "$P" > "$V/margin0.toml"
sed 's/^horizon = 8/horizon = 16/' "$P" > "$V/horizon16.toml"
for v in printed box mu0 margin0 horizon16; do
  if [ "$v" != printed ] && cmp -s "$V/printed.toml" "$V/$v.toml"; then
    echo "trap.sh: the change for $v did not apply to $P" >&2
    exit 1
  fi
done

# The same draw with mu = 0 and with the margin at 0: does the base still cut the speed?
for v in mu0 margin0; do
  "$F" anatomy "$V/$v.toml" --draw 5 --seed 1 --out "$OUT/anatomy-$v"
done

converged() { # the share that converged of one method in a monte_carlo.md
  # The first table's row (the file has more tables with a row per method).
  awk -F'|' -v m="$2" '$2 ~ "^ "m" $" {gsub(/^ +| +$/, "", $3); split($3, a, " "); print a[1] " " a[2]; exit}' "$1"
}
{
  echo "Monte Carlo of \`$P\` with one change each: $DRAWS draws of seed 1 (start offsets), and of seed 1 with --vary-disturbances; the share of draws that converge. \`scripts/trap.sh\`."
  echo
  echo "| change | study | ADRFC | CM4 | CM1 |"
  echo "|---|---|---|---|---|"
  for v in printed box mu0 margin0 horizon16; do
    for study in starts disturbances; do
      extra=()
      [ "$study" = disturbances ] && extra=(--vary-disturbances)
      dir="$OUT/mc-$v-$study"
      $TABLE_ONLY || "$F" sweep "$V/$v.toml" --monte-carlo "$DRAWS" --seed 1 --methods ADRFC,CM4,CM1 "${extra[@]}" --out "$dir" >/dev/null
      md="$dir/monte_carlo.md"
      echo "| $v | $study | $(converged "$md" ADRFC) | $(converged "$md" CM4) | $(converged "$md" CM1) |"
    done
  done
} | tee "$OUT/variants.md"
