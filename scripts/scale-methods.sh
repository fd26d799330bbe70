#!/usr/bin/env bash
# Every method on generated formations of 16 and 64 robots, line and ring (docs/src/guide/scale.md, "What the
# method does at scale"): `fleet experiment` of each, then one Markdown table with per method
# the convergence step (or not conv.) / RMS position error (m) / share of robot-steps in the
# fallback / robot-steps in contact. Needs the release build and python3; writes
# out/scale-methods/table.md. About 3 minutes on two cores.
#   BOX=printed scripts/scale-methods.sh   # the same with the paper's input box as printed
#                                          # (u_e1 >= -0.5487), into out/scale-methods-printed
set -euo pipefail
cd "$(dirname "$0")/.."
F=${FLEET:-target/release/fleet}
O=out/scale-methods
[ "${BOX:-}" = printed ] && O=out/scale-methods-printed
mkdir -p "$O"
cases="line:16 ring:16 line:64 ring:64"
for c in $cases; do
    t=${c%%:*}; n=${c##*:}
    "$F" scenario circle --robots "$n" --topology "$t" --seed 1 > "$O/$t-$n.toml"
    if [ "${BOX:-}" = printed ]; then
        sed -i 's/^u_e_min = \["4\*pi\/25 - 0.7", /u_e_min = [-0.5487, /' "$O/$t-$n.toml"
        grep -q '^u_e_min = \[-0.5487, ' "$O/$t-$n.toml" || { echo "no u_e_min to replace" >&2; exit 1; }
    fi
    "$F" experiment "$O/$t-$n.toml" --out "$O/$t-$n" --quiet > "$O/$t-$n.txt"
done
python3 - "$O" $cases <<'PY' | tee "$O/table.md"
import json, sys
out, cases = sys.argv[1], sys.argv[2:]
runs = {c: json.load(open(f"{out}/{c.replace(':', '-')}/results.json"))["methods"] for c in cases}
print("| method | " + " | ".join(c.replace(":", " ") for c in cases) + " |")
print("|---|" + "---|" * len(cases))
for m in runs[cases[0]]:
    cells = []
    for c in cases:
        r = runs[c][m]["metrics"]
        steps = len(runs[c][m]["series"]["E_f"]) * len(runs[c][m]["series"]["robots"])
        conv = r["convergence_step"]
        cells.append("%s / %.3f / %.0f %% / %d" % (conv if conv is not None else "not conv.",
                     r["rms_position_error"], 100 * r["fallbacks"] / steps, r["contact_robot_steps"]))
    print(f"| {m} | " + " | ".join(cells) + " |")
PY
