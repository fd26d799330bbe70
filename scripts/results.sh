#!/usr/bin/env bash
# Regenerates the tables the book's pages include (docs/src/results/tables/): runs the studies
# and copies each table they write, so that no figure of the results pages is pasted.
#
#   scripts/results.sh           # the fast ones: Table II, every method at scale, faults,
#                                # sensitivity (a few minutes on two cores)
#   scripts/results.sh --all     # and the Monte Carlo, the fallback trap, the safety filter,
#                                # speed, decoders, the cost against N and the live stack's
#                                # timing and robustness (about two hours)
#   scripts/results.sh --only monte-carlo   # one study: paper, scale, faults, sensitivity,
#                                # monte-carlo, trap, safety, speed, decoders, bench-scale,
#                                # live, robust, alpha, ops
#   scripts/results.sh --tables-only         # the table files again from the studies' last
#                                # outputs in out/, without running them (dated by those outputs)
#
# Needs the release build (`cargo build --release --workspace`); FLEET names another binary.
# Each table file starts with a line naming the command, the machine's cores and the date.
set -euo pipefail
cd "$(dirname "$0")/.."
export FLEET=${FLEET:-${CARGO_TARGET_DIR:-target}/release/fleet}
T=docs/src/results/tables
mkdir -p "$T"
ALL=false
ONLY=
RUN=true
case "${1:-}" in
  --all) ALL=true ;;
  --only) ONLY=${2:?--only needs a study}; ALL=true ;;
  --tables-only) ALL=true; RUN=false ;;
  "") ;;
  *) echo "usage: scripts/results.sh [--all | --only STUDY | --tables-only]" >&2; exit 2 ;;
esac

want() { [ -z "$ONLY" ] || [ "$ONLY" = "$1" ]; }

# `stamp CMD SOURCE`: the first line of a table file, what produced it, where and when (the
# date of the study's output).
stamp() {
  echo "*Written by \`scripts/results.sh\` from \`$1\`, on $(nproc) cores ($(uname -m)), $(date -u -r "$2" +%F).*"
  echo
}

# `table NAME CMD SOURCE...`: the sources, one after the other, as $T/NAME.md.
table() {
  local name=$1 cmd=$2
  shift 2
  { stamp "$cmd" "$1"; for f in "$@"; do cat "$f"; echo; done; } > "$T/$name.md"
  echo "wrote $T/$name.md" >&2
}

# `labelled OUT (LABEL FILE)...`: each file under its label, as OUT.
labelled() {
  local out=$1
  shift
  : > "$out"
  while [ $# -gt 1 ]; do
    { echo "$1"; echo; cat "$2"; echo; } >> "$out"
    touch -r "$2" "$out"
    shift 2
  done
}

if want paper; then
  $RUN && scripts/paper-tables.sh >/dev/null
  table paper-tables "scripts/paper-tables.sh" out/paper-tables/tables.md
fi
if want scale; then
  $RUN && scripts/scale-methods.sh >/dev/null
  table scale-methods "scripts/scale-methods.sh" out/scale-methods/table.md
  $RUN && BOX=printed scripts/scale-methods.sh >/dev/null
  table scale-methods-printed "BOX=printed scripts/scale-methods.sh" \
    out/scale-methods-printed/table.md
fi
if want faults; then
  $RUN && "$FLEET" sweep-faults scenarios/paper.toml --out out/sweep-faults >/dev/null
  table faults "fleet sweep-faults scenarios/paper.toml --out out/sweep-faults" \
    out/sweep-faults/table.md
fi
if want sensitivity; then
  set -- --set design.corrections.terminal_set_f_hat_margin=0,0.1,0.2,0.3 \
    --set online.eso_bandwidth=2,5,10
  $RUN && "$FLEET" sweep scenarios/paper.toml "$@" --out out/sensitivity --quiet >/dev/null
  table sensitivity "fleet sweep scenarios/paper.toml $* --out out/sensitivity" \
    out/sensitivity/sensitivity.md
  set --
fi
$ALL || { echo "the fast tables are in $T (--all for the rest)" >&2; exit 0; }

if want monte-carlo; then
  $RUN && scripts/monte-carlo.sh >/dev/null
  for d in monte-carlo-1000 monte-carlo-1000-vary monte-carlo monte-carlo-vary; do
    table "$d" "scripts/monte-carlo.sh (out/$d)" "out/$d/monte_carlo.md"
  done
fi
if want trap; then
  # Without a run, the variants' table is built again from the last run's Monte Carlo outputs.
  if $RUN; then scripts/trap.sh >/dev/null; else scripts/trap.sh --table-only >/dev/null; fi
  table trap-variants "scripts/trap.sh" out/trap/variants.md
  table trap-anatomy "scripts/trap.sh (fleet anatomy, draw 5 of seed 1)" \
    out/trap/anatomy/summary.md out/trap/anatomy-mu0/summary.md \
    out/trap/anatomy-margin0/summary.md
fi
if want safety; then
  $RUN && scripts/safety.sh >/dev/null
  for v in on off; do
    { echo "With the filter $v:"; echo; echo '```text'; cat "out/safety/swap-$v.txt"; echo '```'; } \
      > "out/safety/swap-$v.md"
    touch -r "out/safety/swap-$v.txt" "out/safety/swap-$v.md"
  done
  table safety-swap "scripts/safety.sh (fleet experiment scenarios/swap.toml, filter on and off)" \
    out/safety/swap-on.md out/safety/swap-off.md
  labelled out/safety/monte-carlo.md \
    "**The paper scenario, filter on**" out/safety/mc-paper-on/monte_carlo.md \
    "**The paper scenario, filter off**" out/safety/mc-paper-off/monte_carlo.md \
    "**The ring of 16, filter on**" out/safety/mc-dense-on/monte_carlo.md \
    "**The ring of 16, filter off**" out/safety/mc-dense-off/monte_carlo.md
  table safety-monte-carlo "scripts/safety.sh (Monte Carlo, filter on and off)" \
    out/safety/monte-carlo.md
fi
if want speed; then
  mkdir -p out/speed
  $RUN && "$FLEET" bench scenarios/paper.toml --out out/speed/bench.json > out/speed/bench.txt
  { echo '```text'; cat out/speed/bench.txt; echo '```'; } > out/speed/bench.md
  touch -r out/speed/bench.txt out/speed/bench.md
  table speed "fleet bench scenarios/paper.toml" out/speed/bench.md
fi
if want decoders; then
  INPUTS=${INPUTS:-1000000}
  mkdir -p out/decoders
  # Its output is a Markdown table and a line of totals.
  $RUN && "$FLEET" fuzz-bench --inputs "$INPUTS" --out out/decoders/rows.json > out/decoders/table.md
  table decoders "fleet fuzz-bench --inputs $INPUTS" out/decoders/table.md
fi
if want bench-scale; then
  $RUN && "$FLEET" bench-scale --out out/bench-scale >/dev/null
  table bench-scale "fleet bench-scale --out out/bench-scale" out/bench-scale/scale.md
fi
# `textblock TXT`: TXT as a fenced block in TXT's .md, dated by TXT.
textblock() {
  { echo '```text'; cat "$1"; echo '```'; } > "${1%.txt}.md"
  touch -r "$1" "${1%.txt}.md"
}
if want live; then
  # The live stack's timing from its recording: the paper's four robots and a generated line of
  # 16, 600 steps each (a real-time and a stepped run of each).
  mkdir -p out/live
  if $RUN; then
    "$FLEET" scenario circle --robots 16 > out/live/line16.toml
    "$FLEET" bench-live scenarios/paper.toml --steps 600 --out out/live/paper > out/live/paper.txt
    "$FLEET" bench-live out/live/line16.toml --steps 600 --out out/live/line16 > out/live/line16.txt
  fi
  textblock out/live/paper.txt
  textblock out/live/line16.txt
  labelled out/live/bench-live.md \
    "**The paper's four robots** (\`fleet bench-live scenarios/paper.toml --steps 600\`)" out/live/paper.md \
    "**A generated line of 16** (\`fleet scenario circle --robots 16\`, then \`fleet bench-live\` of it, 600 steps)" out/live/line16.md
  table bench-live "fleet bench-live scenarios/paper.toml --steps 600, and of a generated line of 16" out/live/bench-live.md
fi
if want robust; then
  # Real-time runs under a pose delay, with the delay compensation (the default) and without.
  RUNS=${RUNS:-3}
  mkdir -p out/robust
  sed 's/^\[online\]$/[online]\ndelay_compensation = false/' scenarios/paper.toml \
    > out/robust/paper-no-compensation.toml
  if $RUN; then
    "$FLEET" bench-robust scenarios/paper.toml --runs "$RUNS" --delays 0,0.01,0.02,0.04 \
      --out out/robust/on >/dev/null
    "$FLEET" bench-robust out/robust/paper-no-compensation.toml --runs "$RUNS" \
      --delays 0.02,0.04 --out out/robust/off >/dev/null
  fi
  labelled out/robust/robust.md \
    "**With the delay compensation** (the default)" out/robust/on/robust.md \
    "**Without it** (\`[online] delay_compensation = false\`)" out/robust/off/robust.md
  table robust "fleet bench-robust scenarios/paper.toml --runs $RUNS (and without the compensation)" \
    out/robust/robust.md
fi
if want alpha; then
  # The barrier condition's alpha on a generated line of 32 (VMRs 0.66 m apart): ADRFC's
  # convergence step and robot-steps in the fallback per seed, alpha 0.5 and 1.
  mkdir -p out/alpha
  if $RUN; then
    for seed in 1 2 3 4; do
      "$FLEET" scenario circle --robots 32 --seed "$seed" > "out/alpha/line32-$seed.toml"
      for a in 0.5 1; do
        f="out/alpha/line32-$seed-alpha$a.toml"
        sed "s/^\[safety\]$/[safety]\nalpha = $a/" "out/alpha/line32-$seed.toml" > "$f"
        "$FLEET" experiment "$f" --methods ADRFC --out "out/alpha/$seed-$a" --quiet \
          >/dev/null
      done
    done
  fi
  python3 - > out/alpha/table.md <<'PY'
import json
print("| seed | alpha = 0.5 | alpha = 1 |")
print("|---|---|---|")
for seed in (1, 2, 3, 4):
    cells = []
    for a in ("0.5", "1"):
        m = json.load(open(f"out/alpha/{seed}-{a}/results.json"))["methods"]["ADRFC"]["metrics"]
        conv = m["convergence_step"]
        cells.append("%s / %d" % (conv if conv is not None else "not conv.", m["fallbacks"]))
    print(f"| {seed} | " + " | ".join(cells) + " |")
PY
  touch -r out/alpha/1-1/results.json out/alpha/table.md
  table alpha "scripts/results.sh --only alpha (fleet experiment of a generated line of 32, ADRFC)" \
    out/alpha/table.md
fi
if want ops; then
  # The e-stop's latency and the recorder's throughput.
  mkdir -p out/ops
  if $RUN; then
    "$FLEET" bench-estop --out out/ops/bench-estop > out/ops/estop.txt
    "${FLEET%/*}/recorder" bench --steps 5000 --runs 3 --dir out/ops/recorder-bench > out/ops/recorder.txt
  fi
  textblock out/ops/estop.txt
  textblock out/ops/recorder.txt
  table estop "fleet bench-estop" out/ops/estop.md
  table recorder-bench "recorder bench --steps 5000 --runs 3" out/ops/recorder.md
fi
echo "wrote the tables in $T" >&2
