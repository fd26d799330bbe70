#!/usr/bin/env python3
"""Opens URL in headless Chromium, waits until the page has drawn into a canvas for WAIT
seconds, and writes a PNG screenshot, through the DevTools protocol (Python's standard library
only: a minimal WebSocket client, RFC 6455, for the protocol's JSON messages).

    python3 scripts/screenshot.py URL OUT.png [--wait 20] [--size 1600x900] [--state KEY]

With --state KEY, after the shot the page's local storage item KEY is printed once the viewer
has saved its settings there (it does every 30 s): what the viewer kept of them.
"""
import argparse
import base64
import json
import os
import shutil
import socket
import struct
import subprocess
import tempfile
import time
import urllib.request

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("url")
ap.add_argument("out")
ap.add_argument("--wait", type=float, default=20.0, help="seconds after the canvas appears")
ap.add_argument("--size", default="1600x900")
ap.add_argument("--port", type=int, default=9333, help="DevTools port")
ap.add_argument("--state", help="print this local storage item after leaving the page")
args = ap.parse_args()
w, h = args.size.split("x")

browser = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
if not browser:
    raise SystemExit("no chromium on PATH (scripts/check-web.sh installs Debian's)")
profile = tempfile.mkdtemp(prefix="adrfc-chromium-")
proc = subprocess.Popen(
    [browser, "--headless=new", "--no-sandbox", "--use-angle=swiftshader",
     "--enable-unsafe-swiftshader", f"--window-size={w},{h}", f"--user-data-dir={profile}",
     f"--remote-debugging-port={args.port}", "--no-first-run", args.url],
    stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)


class Ws:
    """A WebSocket client: text frames out (masked), frames in."""

    def __init__(self, url):
        host, rest = url[len("ws://"):].split("/", 1)
        h, p = host.split(":")
        self.s = socket.create_connection((h, int(p)), timeout=180)
        key = base64.b64encode(os.urandom(16)).decode()
        self.s.sendall((f"GET /{rest} HTTP/1.1\r\nHost: {host}\r\nUpgrade: websocket\r\n"
                        f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                        "Sec-WebSocket-Version: 13\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.s.recv(1)
        if b" 101 " not in head.split(b"\r\n")[0]:
            raise SystemExit(f"DevTools refused the WebSocket: {head!r}")

    def send(self, text):
        data = text.encode()
        mask = os.urandom(4)
        n = len(data)
        hdr = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                               bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536 else
                               bytes([0x80 | 127]) + struct.pack(">Q", n))
        self.s.sendall(hdr + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def _exact(self, n):
        b = b""
        while len(b) < n:
            chunk = self.s.recv(n - len(b))
            if not chunk:
                raise SystemExit("DevTools closed the connection")
            b += chunk
        return b

    def recv(self):
        msg = b""
        while True:
            b0, b1 = self._exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._exact(8))[0]
            msg += self._exact(n)
            if b0 & 0x80:
                return msg.decode()


def call(ws, n, method, params=None):
    ws.send(json.dumps({"id": n, "method": method, "params": params or {}}))
    while True:
        m = json.loads(ws.recv())
        if m.get("id") == n:
            return m.get("result", {})


try:
    pages = None
    for _ in range(100):
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{args.port}/json") as r:
                pages = [p for p in json.load(r) if p.get("type") == "page"]
            if pages:
                break
        except OSError:
            pass
        time.sleep(0.2)
    if not pages:
        raise SystemExit("headless Chromium did not open the page")
    ws = Ws(pages[0]["webSocketDebuggerUrl"])
    # The page's canvas is hidden until the viewer's wasm has started and draws into it.
    started = time.time()
    while True:
        r = call(ws, 1, "Runtime.evaluate",
                 {"expression": "document.querySelectorAll('canvas:not(.hidden)').length",
                  "returnByValue": True})
        if r.get("result", {}).get("value", 0) > 0:
            break
        if time.time() - started > 120:
            raise SystemExit("the viewer did not start within 120 s")
        time.sleep(0.5)
    print(f"viewer started after {time.time() - started:.1f} s; waiting {args.wait:.0f} s for the stream")
    time.sleep(args.wait)
    shot = call(ws, 2, "Page.captureScreenshot", {"format": "png"})
    with open(args.out, "wb") as f:
        f.write(base64.b64decode(shot["data"]))
    print(f"wrote {args.out}")
    if args.state:
        # The viewer saves its state every 30 s: poll the page's local storage until the item
        # holds more than what the page seeded (at most 60 s).
        value, until = None, time.time() + 60
        while time.time() < until:
            r = call(ws, 3, "Runtime.evaluate",
                     {"expression": f"localStorage.getItem({json.dumps(args.state)})",
                      "returnByValue": True})
            value = r.get("result", {}).get("value")
            if value and "time_panel" in value:
                break
            time.sleep(5)
        print(f"local storage {args.state}: {value}")
finally:
    proc.terminate()
    proc.wait(timeout=10)
    shutil.rmtree(profile, ignore_errors=True)
