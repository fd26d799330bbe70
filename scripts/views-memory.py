#!/usr/bin/env python3
"""Memory of the browser views over a long run: starts `fleet up` on the paper scenario in real
time with --web and --foxglove, opens the viewer's page in headless Chromium, subscribes a
Foxglove client to every channel (it reads all it is sent), and samples every 10 s the
memory of the recorder and of the browser (the proportional set size, summed over all its
processes). Writes a CSV and
prints the first, largest and last samples.

    python3 scripts/views-memory.py [--minutes 10] [--bin target/release] [--out out/views-memory]
        [--phase live|replay|both] [--window 800,450] [--web-hz N] [--viewer-mb N]
        [--history-mb N]

The replay phase replays the live phase's recording (in --out) at 1x to the browser alone.
The CSV has the browser's total, its page's (renderer) and its GPU process's share; the
browser's console goes to OUT/browser.log (the page's reloads among it).

Python's standard library only; Chromium as scripts/check-web.sh installs it.
"""
import argparse
import base64
import json
import os
import re
import shutil
import socket
import struct
import subprocess
import tempfile
import threading
import time

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("--minutes", type=float, default=10.0)
ap.add_argument("--bin", default="target/release")
ap.add_argument("--out", default="out/views-memory")
ap.add_argument("--web-port", type=int, default=9090)
ap.add_argument("--foxglove-port", type=int, default=8765)
ap.add_argument("--window", default="800,450",
                help="the browser's window, W,H (a software renderer on 2 cores keeps up with "
                     "800,450 and not with 1600,900)")
ap.add_argument("--phase", choices=["live", "replay", "both"], default="both")
ap.add_argument("--web-hz", help="the views' --web-hz (default: the recorder's)")
ap.add_argument("--viewer-mb", help="the views' --web-viewer-memory-mb (default: the recorder's)")
ap.add_argument("--history-mb", help="the views' --web-memory-mb (default: the recorder's)")
ap.add_argument("--browser-live", action="store_true",
                help="also open the browser during the live run (on this machine as well)")
args = ap.parse_args()
os.makedirs(args.out, exist_ok=True)
steps = int(args.minutes * 60 / 0.05)


def pss_kib(pid):
    """Proportional set size: a page shared by n processes counts 1/n in each, so that the
    browser's processes add up to what they hold together."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            for line in f:
                if line.startswith("Pss:"):
                    return int(line.split()[1])
    except OSError:
        pass
    return 0


def pids_with(*parts):
    out = []
    for p in os.listdir("/proc"):
        if not p.isdigit():
            continue
        try:
            with open(f"/proc/{p}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except OSError:
            continue
        text = b" ".join(argv).decode(errors="replace")
        if all(x in text for x in parts):
            out.append(int(p))
    return out


class Foxglove(threading.Thread):
    """A Foxglove client (foxglove.sdk.v1) that subscribes to every channel and reads all."""

    def __init__(self, port):
        super().__init__(daemon=True)
        self.port, self.messages, self.subscribed = port, 0, 0

    def run(self):
        s = socket.create_connection(("127.0.0.1", self.port), timeout=600)
        key = base64.b64encode(os.urandom(16)).decode()
        s.sendall((f"GET / HTTP/1.1\r\nHost: 127.0.0.1:{self.port}\r\nUpgrade: websocket\r\n"
                   f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n"
                   "Sec-WebSocket-Protocol: foxglove.sdk.v1\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += s.recv(1)
        f = s.makefile("rb")

        def exact(n):
            b = f.read(n)
            if len(b) < n:
                raise EOFError
            return b

        def send(text):
            data, mask = text.encode(), os.urandom(4)
            n = len(data)
            hdr = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                                   bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536 else
                                   bytes([0x80 | 127]) + struct.pack(">Q", n))
            s.sendall(hdr + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

        try:
            while True:
                b0, b1 = exact(2)
                n = b1 & 0x7F
                if n == 126:
                    n = struct.unpack(">H", exact(2))[0]
                elif n == 127:
                    n = struct.unpack(">Q", exact(8))[0]
                payload = exact(n)
                if b0 & 0x0F == 0x1:
                    m = json.loads(payload)
                    if m.get("op") == "advertise":
                        subs = [{"id": c["id"], "channelId": c["id"]} for c in m["channels"]]
                        self.subscribed += len(subs)
                        send(json.dumps({"op": "subscribe", "subscriptions": subs}))
                elif b0 & 0x0F == 0x2:
                    self.messages += 1
        except (EOFError, OSError):
            return


def sample_loop(proc, recorder_parts, profile, fox, csv_path):
    """Samples until `proc` ends: the recorder (the process whose command line has all of
    `recorder_parts`), the browser of `profile`, the Foxglove client's count."""
    csv = open(csv_path, "w")
    csv.write("seconds,recorder_mib,browser_mib,renderer_mib,gpu_mib,foxglove_messages\n")
    samples, t0 = [], time.time()
    while proc.poll() is None:
        rec = sum(pss_kib(p) for p in pids_with(*recorder_parts)) / 1024
        page = sum(pss_kib(p) for p in pids_with(profile)) / 1024 if profile else 0.0
        # Which of the browser's processes holds it: the page's (the viewer's wasm heap) or
        # the GPU process (software rendering here).
        renderer = sum(pss_kib(p) for p in pids_with(profile, "--type=renderer")) / 1024 \
            if profile else 0.0
        gpu = sum(pss_kib(p) for p in pids_with(profile, "--type=gpu-process")) / 1024 \
            if profile else 0.0
        n = fox.messages if fox else 0
        t = time.time() - t0
        samples.append((t, rec, page))
        csv.write(f"{t:.0f},{rec:.1f},{page:.1f},{renderer:.1f},{gpu:.1f},{n}\n")
        csv.flush()
        print(f"{t:6.0f} s  recorder {rec:7.1f} MiB  browser {page:7.1f} MiB (page "
              f"{renderer:.0f}, GPU {gpu:.0f})  foxglove {n} messages", flush=True)
        time.sleep(10)
    live = [s for s in samples if s[1] > 0]
    if not live:
        raise SystemExit("no sample of the recorder")
    for name, i in [("recorder", 1)] + ([("browser", 2)] if profile else []):
        first, last = live[0], live[-1]
        top = max(live, key=lambda s: s[i])
        print(f"{name}: {first[i]:.0f} MiB at {first[0]:.0f} s, at most {top[i]:.0f} MiB "
              f"({top[0]:.0f} s), {last[i]:.0f} MiB at {last[0]:.0f} s")
    print(f"samples in {csv_path}")


def wait_for(log_path, pattern, proc):
    for _ in range(600):
        with open(log_path) as f:
            if re.search(pattern, f.read()):
                return
        if proc.poll() is not None:
            raise SystemExit(f"ended early: see {log_path}")
        time.sleep(0.2)
    raise SystemExit(f"no {pattern!r} in {log_path}")


def open_browser(profile):
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if not chromium:
        raise SystemExit("no chromium on PATH (scripts/check-web.sh installs Debian's)")
    return subprocess.Popen(
        [chromium, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
         "--enable-unsafe-swiftshader", f"--window-size={args.window}", f"--user-data-dir={profile}",
         "--no-first-run", "--enable-logging=stderr", "--v=0", f"http://127.0.0.1:{args.web_port}/"],
        stdout=subprocess.DEVNULL, stderr=open(os.path.join(args.out, "browser.log"), "w"))


views = ["--web", f"127.0.0.1:{args.web_port}", "--foxglove", f"127.0.0.1:{args.foxglove_port}"]
if args.web_hz is not None:
    views += ["--web-hz", args.web_hz]
if args.viewer_mb is not None:
    views += ["--web-viewer-memory-mb", args.viewer_mb]
if args.history_mb is not None:
    views += ["--web-memory-mb", args.history_mb]
run = os.path.join(args.out, "run")
profile = tempfile.mkdtemp(prefix="adrfc-chromium-")
procs = []
try:
    if args.phase in ("live", "both"):
        print(f"live: fleet up, {steps} steps in real time, --web and --foxglove, a Foxglove "
              f"client reading every channel{', and the browser' if args.browser_live else ''}")
        log = os.path.join(args.out, "fleet-up.log")
        up = subprocess.Popen(
            [os.path.join(args.bin, "fleet"), "up", "scenarios/paper.toml", "--out", run,
             "--no-rrd", "--clock", "realtime", "--steps", str(steps)] + views,
            stdout=open(log, "w"), stderr=subprocess.STDOUT)
        procs.append(up)
        wait_for(log, r"Rerun web viewer.*http://", up)
        if args.browser_live:
            procs.append(open_browser(profile))
        fox = Foxglove(args.foxglove_port)
        fox.start()
        sample_loop(up, ("recorder", "record", run), profile if args.browser_live else None,
                    fox, os.path.join(args.out, "live.csv"))
        print(f"fleet up exit {up.returncode}; Foxglove client: {fox.messages} messages on "
              f"{fox.subscribed} channels")
    if args.phase in ("replay", "both"):
        print(f"replay: recorder replay {run}/run.mcap --web --foxglove at 1x, the browser "
              "and a Foxglove client watching")
        log = os.path.join(args.out, "replay.log")
        rp = subprocess.Popen(
            [os.path.join(args.bin, "recorder"), "replay", os.path.join(run, "run.mcap"),
             "--listen", "tcp/127.0.0.1:0"] + views,
            stdout=open(log, "w"), stderr=subprocess.STDOUT)
        procs.append(rp)
        wait_for(log, r"Foxglove WebSocket server", rp)
        procs.append(open_browser(profile))
        fox = Foxglove(args.foxglove_port)
        fox.start()
        # The replay keeps serving after its end: stop it then.
        def stop_at_end():
            while rp.poll() is None:
                with open(log) as f:
                    if "serving the views until" in f.read():
                        time.sleep(10)
                        rp.send_signal(2)
                        return
                time.sleep(1)
        threading.Thread(target=stop_at_end, daemon=True).start()
        sample_loop(rp, ("recorder", "replay", run), profile, fox,
                    os.path.join(args.out, "replay.csv"))
finally:
    for p in reversed(procs):
        if p.poll() is None:
            p.send_signal(2)
            try:
                p.wait(timeout=60)
            except subprocess.TimeoutExpired:
                p.kill()
    shutil.rmtree(profile, ignore_errors=True)
    # What the viewer said about its memory: its limit reached, and the page's reloads.
    console = os.path.join(args.out, "browser.log")
    if os.path.exists(console):
        with open(console, errors="replace") as f:
            text = f.read()
        print(f"browser console ({console}): the viewer reached its memory limit "
              f"{text.count('Reached memory limit')} time(s); the page reloaded itself "
              f"{text.count('adrfc: the viewer')} time(s)")
