"""Screenshot of the Rerun web viewer showing a recorded run (for the README).

    python -m rtctl.bench.screenshot RUN_DIR docs/img/viewer.png [--wait 20]   (the command line)

Serves RUN_DIR/telemetry.rrd with `rerun --serve-web` (free ports), opens it
in headless Chromium (Debian's `chromium`; WebGL through SwiftShader), waits
real time for the wasm viewer to load (`--screenshot` with a virtual-time
budget stops before the wasm module is compiled), and captures the page over
the DevTools protocol. Both processes are stopped by their own pid.
"""

from __future__ import annotations

import base64
import json
import os
import shutil
import socket
import struct
import subprocess
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--use-gl=swiftshader", "--enable-unsafe-swiftshader"]


class DevTools:
    """The smallest WebSocket client the DevTools protocol needs (RFC 6455 text frames)."""

    def __init__(self, ws_url: str):
        u = urllib.parse.urlparse(ws_url)
        self.sock = socket.create_connection((u.hostname, u.port), timeout=300)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f"GET {u.path} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\n"
                           f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
                           "Sec-WebSocket-Version: 13\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            head += self.sock.recv(1)
        if b" 101 " not in head.split(b"\r\n", 1)[0]:
            raise RuntimeError(f"DevTools handshake failed: {head[:80]!r}")
        self.next_id = 0

    def _send(self, text: str) -> None:
        data, mask = text.encode(), os.urandom(4)
        n = len(data)
        hdr = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                               bytes([0x80 | 126]) + struct.pack(">H", n) if n < 65536 else
                               bytes([0x80 | 127]) + struct.pack(">Q", n))
        self.sock.sendall(hdr + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def _exact(self, n: int) -> bytes:
        buf = b""
        while len(buf) < n:
            chunk = self.sock.recv(n - len(buf))
            if not chunk:
                raise RuntimeError("DevTools connection closed")
            buf += chunk
        return buf

    def _recv(self) -> str:
        parts = []
        while True:
            b0, b1 = self._exact(2)
            n = b1 & 0x7F
            if n == 126:
                n = struct.unpack(">H", self._exact(2))[0]
            elif n == 127:
                n = struct.unpack(">Q", self._exact(8))[0]
            parts.append(self._exact(n))
            if b0 & 0x80:
                return b"".join(parts).decode()

    def call(self, method: str, **params):
        self.next_id += 1
        self._send(json.dumps({"id": self.next_id, "method": method, "params": params}))
        while True:
            msg = json.loads(self._recv())
            if msg.get("id") == self.next_id:
                if "error" in msg:
                    raise RuntimeError(f"{method}: {msg['error']}")
                return msg.get("result", {})


def _wait_ready(dt: DevTools, timeout_s: float) -> None:
    """Until the page has a canvas and answers promptly twice (wasm compiled, viewer running)."""
    deadline, quick = time.monotonic() + timeout_s, 0
    while time.monotonic() < deadline and quick < 2:
        a = time.monotonic()
        r = dt.call("Runtime.evaluate", expression="document.querySelectorAll('canvas').length")
        has_canvas = r.get("result", {}).get("value", 0) > 0
        quick = quick + 1 if has_canvas and time.monotonic() - a < 2.0 else 0
        time.sleep(2.0)


def screenshot(rrd: Path, out: Path, wait_s: float = 20.0, size: tuple[int, int] = (1600, 1000)) -> str:
    from .viewer import free_port, rerun_command, stop_process

    chromium = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
    if not chromium:
        raise SystemExit("no chromium found: `apt-get install -y chromium`")
    web, grpc, devtools = free_port(), free_port(), free_port()
    serve = rerun_command() + ["--serve-web", "--web-viewer-port", str(web), "--port", str(grpc), str(rrd)]
    url = f"http://127.0.0.1:{web}/?url=" + urllib.parse.quote(f"rerun+http://127.0.0.1:{grpc}/proxy", safe="")
    profile = tempfile.mkdtemp(prefix="rtctl-chromium-")
    browser_cmd = [chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", f"--window-size={size[0]},{size[1]}",
                   f"--remote-debugging-port={devtools}", "about:blank"]
    server = subprocess.Popen(serve, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    browser = subprocess.Popen(browser_cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                tabs = json.load(urllib.request.urlopen(f"http://127.0.0.1:{devtools}/json", timeout=2))
                page = next(t for t in tabs if t.get("type") == "page")
                break
            except Exception:
                if time.monotonic() > deadline:
                    raise SystemExit("chromium's DevTools endpoint did not come up")
                time.sleep(0.3)
        dt = DevTools(page["webSocketDebuggerUrl"])
        dt.call("Emulation.setDeviceMetricsOverride", width=size[0], height=size[1], deviceScaleFactor=1,
                mobile=False)
        dt.call("Page.navigate", url=url)
        _wait_ready(dt, timeout_s=300.0)
        time.sleep(wait_s)                     # let it stream the recording and draw
        png = base64.b64decode(dt.call("Page.captureScreenshot", format="png")["data"])
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_bytes(png)
    finally:
        stop_process(browser)
        stop_process(server)
        shutil.rmtree(profile, ignore_errors=True)
    return " ".join(serve) + "\n" + " ".join(browser_cmd[:-1]) + f" {url}"
