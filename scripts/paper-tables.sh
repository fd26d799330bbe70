#!/usr/bin/env bash
# Table II and the early-disturbance table for the corrected paper scenarios and the printed
# ones, side by side (docs/src/paper/experiment.md, "What the simulation shows"): out/paper-tables/tables.md. Needs
# the release build (`cargo build --release -p fleet`); under a minute on two cores.
set -euo pipefail
cd "$(dirname "$0")/.."
F=${FLEET:-target/release/fleet}
OUT=${OUT:-out/paper-tables}
mkdir -p "$OUT"
table() { # the Table II rows of `fleet experiment`'s output (15 columns), one line per method
  sed 's/not conv\./not-conv./' "$1" | awk '/^method /{on=1; next} on && NF==15 {print} on && NF!=15 {on=0}'
}
{
  for pair in "paper paper-as-printed" "paper-early-disturbance paper-early-disturbance-as-printed"; do
    set -- $pair
    for s in "$1" "$2"; do
      "$F" experiment "scenarios/$s.toml" --out "$OUT/$s" > "$OUT/$s.txt"
    done
    echo "\`scenarios/$1.toml\` (corrected box) against \`scenarios/$2.toml\` (printed box); each cell corrected / printed. \`scripts/paper-tables.sh\`."
    echo
    echo "| method | conv. | transient peak | steady peak | RMS pos (m) | late e_f | Nash rounds | fallbacks |"
    echo "|---|---|---|---|---|---|---|---|"
    join <(table "$OUT/$1.txt" | sort) <(table "$OUT/$2.txt" | sort) | sort -k1,1 |
      awk '{printf "| %s | %s / %s | %.3f / %.3f | %s / %s | %.3f / %.3f | %.3f / %.3f | %.2f / %.2f | %s / %s |\n",
        $1, $2, $16, $3, $17, $4, $18, $5, $19, $8, $22, $11, $25, $12, $26}'
    echo
  done
} | sed 's/not-conv\./not conv./g' | tee "$OUT/tables.md"
