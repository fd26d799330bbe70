#!/usr/bin/env bash
# A real browser on the served Rerun web viewer: installs Debian's Chromium when it is missing,
# starts `fleet up --web` on the paper scenario (real time), opens the page in headless
# Chromium (software WebGL), waits for the viewer to draw and the stream to fill it, and takes
# a screenshot. Says where it wrote it. The browser opens the bare address (the page sends it
# on to the stream), and the memory limit the viewer saved in its settings is printed after the
# shot (it fails when the viewer saved none).
#
#   scripts/check-web.sh                     # -> out/web/web-viewer.png
#   OUT=docs/src/images/web-viewer.png scripts/check-web.sh
#
# BIN: the folder of the stack's binaries (default target/release); WAIT: seconds of stream
# before the shot (default 20); PORT, GRPC: the page's and the stream's ports (9090, 9876).
set -euo pipefail
cd "$(dirname "$0")/.."
BIN=${BIN:-target/release}
OUT=${OUT:-out/web/web-viewer.png}
WAIT=${WAIT:-20}
PORT=${PORT:-9090}
GRPC=${GRPC:-9876}
if ! command -v chromium >/dev/null; then
    echo "installing Debian's chromium"
    if [ "$(id -u)" = 0 ]; then
        apt-get install -y --no-install-recommends chromium
    elif sudo -n true 2>/dev/null; then
        sudo apt-get install -y --no-install-recommends chromium
    else
        echo "chromium is missing: run  sudo apt-get install -y --no-install-recommends chromium" >&2
        exit 2
    fi
fi
[ -x "$BIN/fleet" ] || { echo "$BIN/fleet is not built: cargo build --release --workspace --locked" >&2; exit 2; }
mkdir -p "$(dirname "$OUT")" out/web
"$BIN/fleet" up scenarios/paper.toml --out out/web/run --no-rrd \
    --web "127.0.0.1:$PORT" --web-grpc-port "$GRPC" > out/web/fleet-up.log 2>&1 &
UP=$!
trap 'kill -INT $UP 2>/dev/null || true; wait $UP 2>/dev/null || true' EXIT
# The launcher prints the URL once every component is up.
for _ in $(seq 1 600); do
    URL=$(grep -o 'http://[^ ]*proxy' out/web/fleet-up.log | head -1 || true)
    [ -n "$URL" ] && break
    kill -0 $UP 2>/dev/null || { cat out/web/fleet-up.log >&2; exit 1; }
    sleep 0.2
done
[ -n "${URL:-}" ] || { echo "fleet up printed no viewer URL" >&2; exit 1; }
echo "viewer: $URL (opening http://127.0.0.1:$PORT/)"
python3 scripts/screenshot.py "http://127.0.0.1:$PORT/" "$OUT" --wait "$WAIT" --state app \
    | tee out/web/screenshot.log
# The page seeds `(app_options:(memory_limit:Some(N)))` only; a state with the viewer's own
# fields (its time panel) was written back by the viewer, which therefore read the seed.
STATE=$(grep '^local storage app:' out/web/screenshot.log || true)
case "$STATE" in
    *time_panel*memory_limit:Some\(*\)*|*memory_limit:Some\(*\)*time_panel*)
        echo "viewer kept $(echo "$STATE" | grep -o 'memory_limit:Some([0-9]*)')" ;;
    *) echo "the viewer did not save a memory limit: ${STATE:-no state}" >&2; exit 1 ;;
esac
