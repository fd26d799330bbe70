#!/usr/bin/env bash
# Regenerates the tables the book's pages include (docs/src/results/tables/): runs the scripts
# that measure them and copies each table they write. `scripts/results.sh` runs the fast ones
# (paper tables, every method at scale: a few minutes on two cores); `--all` adds the Monte
# Carlo, the fallback trap and the safety studies (about an hour). Needs the release build
# (`cargo build --release --workspace`).
set -euo pipefail
cd "$(dirname "$0")/.."
T=docs/src/results/tables
mkdir -p "$T"
scripts/paper-tables.sh >/dev/null
cp out/paper-tables/tables.md "$T/paper-tables.md"
scripts/scale-methods.sh >/dev/null
cp out/scale-methods/table.md "$T/scale-methods.md"
if [ "${1:-}" = "--all" ]; then
  scripts/monte-carlo.sh
  scripts/trap.sh
  scripts/safety.sh
fi
echo "wrote the tables in $T" >&2
