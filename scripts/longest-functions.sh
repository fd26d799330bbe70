#!/usr/bin/env bash
# The longest functions of the workspace's production code (tests and test modules left out):
# `scripts/longest-functions.sh [N]` prints the N longest (default 15) with their line counts.
set -euo pipefail
cd "$(dirname "$0")/.."
python3 - "${1:-15}" <<'PY'
import re, sys, pathlib
n = int(sys.argv[1])
found = []
for f in pathlib.Path('.').glob('*/src/**/*.rs'):
    if str(f).startswith(('vendor', 'target', 'tests/')):
        continue
    lines = f.read_text().split('\n')
    # The test module: `#[cfg(test)]` then `mod` (a `#[cfg(test)] use` is not one).
    stop = next((i for i, l in enumerate(lines)
                 if l.startswith('#[cfg(test)]') and i + 1 < len(lines)
                 and re.match(r'(pub )?mod ', lines[i + 1])), len(lines))
    for i, l in enumerate(lines[:stop]):
        m = re.match(r'^(\s*)(pub(\([a-z]+\))? )?(const )?(async )?fn (\w+)', l)
        if not m or l.rstrip().endswith(';'):
            continue
        ind = m.group(1)
        for j in range(i + 1, stop):
            if lines[j] == ind + '}':
                found.append((j - i + 1, f'{f}:{i + 1}', m.group(6)))
                break
for length, where, name in sorted(found, reverse=True)[:n]:
    print(f'{length:5} {name:32} {where}')
PY
