"""A page opened in headless Chromium, through the DevTools protocol, with the standard library.

:func:`inspect_page` starts Chromium (``--remote-debugging-port=0``), opens the page in a
1366 × 900 viewport (a laptop screen), waits for its load event, and returns what a reader would
meet: every image's natural size, every table's box and the box of the element that scrolls it,
the page's own width, each console error or uncaught exception, and a PNG screenshot.

The protocol runs over one WebSocket (RFC 6455): a minimal client below (text frames out,
masked; text, continuation, ping and close frames in), so no browser-automation package is needed.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
import secrets
import shutil
import signal
import socket
import struct
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import pytest

WIDTH_PX, HEIGHT_PX = 1366, 900
_WS_GUID = "258EAFA5-E914-47DA-95CA-C5AB0DC85B11"
_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-extensions",
    "--no-first-run",
    "--no-default-browser-check",
    "--remote-debugging-port=0",
    f"--window-size={WIDTH_PX},{HEIGHT_PX}",
)

# what the page shows a reader, measured in the page itself
_MEASURE_JS = """(() => {
  const vw = document.documentElement.clientWidth;
  const scrollerOf = (el) => {
    for (let p = el.parentElement; p && p !== document.body; p = p.parentElement) {
      const ox = getComputedStyle(p).overflowX;
      if (ox === "auto" || ox === "scroll") return p;
    }
    return null;
  };
  const tables = [...document.querySelectorAll("table")].map((t) => {
    const r = t.getBoundingClientRect(), s = scrollerOf(t);
    return {left: r.left, right: r.right, width: r.width,
            scroller_right: s ? s.getBoundingClientRect().right : null,
            scroller_scroll_width: s ? s.scrollWidth : null,
            scroller_client_width: s ? s.clientWidth : null};
  });
  const images = [...document.images].map((i) => ({
    alt: i.alt, complete: i.complete, natural_width: i.naturalWidth,
    natural_height: i.naturalHeight, shown_width: i.getBoundingClientRect().width}));
  return {title: document.title, viewport_width: vw, page_scroll_width:
          document.documentElement.scrollWidth, tables, images};
})()"""


def chromium_or_skip() -> str:
    """The Chromium executable; in CI (``COSIM_CI`` set by ``.ci/run``) its absence FAILS."""
    exe = shutil.which("chromium") or shutil.which("chromium-browser")
    if exe is None:
        if os.environ.get("COSIM_CI"):
            pytest.fail("chromium is not installed: .ci/run installs it (apt-get install chromium)")
        pytest.skip("chromium is not installed (apt-get install chromium)")
    return exe


# --- a minimal WebSocket client ---------------------------------------------------------------


class _WebSocket:
    def __init__(self, url: str, timeout_s: float) -> None:
        u = urlparse(url)
        self.sock = socket.create_connection((u.hostname, u.port), timeout=timeout_s)
        key = base64.b64encode(secrets.token_bytes(16)).decode("ascii")
        self.sock.sendall(
            (
                f"GET {u.path} HTTP/1.1\r\nHost: {u.hostname}:{u.port}\r\nUpgrade: websocket\r\n"
                f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
            ).encode("ascii")
        )
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError("DevTools closed the connection during the handshake")
            head += chunk
        head, self._buf = head.split(b"\r\n\r\n", 1)
        accept = base64.b64encode(hashlib.sha1((key + _WS_GUID).encode()).digest()).decode()
        status, *lines = head.decode("latin-1").split("\r\n")
        headers = {k.strip().lower(): v.strip() for k, _, v in (h.partition(":") for h in lines)}
        if " 101 " not in f"{status} " or headers.get("sec-websocket-accept") != accept:
            raise ConnectionError(f"not a WebSocket upgrade: {status}")

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(1 << 20)
            if not chunk:
                raise ConnectionError("DevTools closed the connection")
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def _send_frame(self, opcode: int, payload: bytes) -> None:
        n = len(payload)
        head = bytes([0x80 | opcode])
        if n < 126:
            head += bytes([0x80 | n])
        elif n < 1 << 16:
            head += bytes([0x80 | 126]) + struct.pack(">H", n)
        else:
            head += bytes([0x80 | 127]) + struct.pack(">Q", n)
        mask = secrets.token_bytes(4)
        masked = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
        self.sock.sendall(head + mask + masked)

    def send_text(self, text: str) -> None:
        self._send_frame(0x1, text.encode("utf-8"))

    def recv_text(self) -> str:
        message = b""
        while True:
            b0, b1 = self._read(2)
            opcode, n = b0 & 0x0F, b1 & 0x7F
            if n == 126:
                (n,) = struct.unpack(">H", self._read(2))
            elif n == 127:
                (n,) = struct.unpack(">Q", self._read(8))
            mask = self._read(4) if b1 & 0x80 else b""
            payload = self._read(n)
            if mask:
                payload = bytes(b ^ mask[i % 4] for i, b in enumerate(payload))
            if opcode == 0x8:
                raise ConnectionError("DevTools closed the WebSocket")
            if opcode == 0x9:
                self._send_frame(0xA, payload)
                continue
            if opcode in (0x0, 0x1, 0x2):
                message += payload
                if b0 & 0x80:
                    return message.decode("utf-8")

    def close(self) -> None:
        try:
            self._send_frame(0x8, b"")
        except OSError:
            pass
        self.sock.close()


# --- the page ------------------------------------------------------------------------------------


@dataclass
class PageReport:
    """What headless Chromium saw of one page (``measure``: see ``_MEASURE_JS``)."""

    measure: dict[str, Any]
    console_errors: list[str]
    screenshot_png: bytes
    events: list[str] = field(default_factory=list)

    def problems(self) -> list[str]:
        """Every way the page fails a reader on a 1366 px screen (empty: none)."""
        m, out = self.measure, list(self.console_errors)
        vw = m["viewport_width"]
        for img in m["images"]:
            if not (img["complete"] and img["natural_width"] > 0):
                out.append(f"image not loaded: {img['alt']!r}")
            elif img["shown_width"] > vw + 0.5:
                out.append(f"image wider than the screen: {img['alt']!r}")
        for i, t in enumerate(m["tables"]):
            fits = t["left"] >= -0.5 and t["right"] <= vw + 0.5
            scrolls = t["scroller_right"] is not None and t["scroller_right"] <= vw + 0.5
            if not (fits or scrolls):
                out.append(f"table {i} ({t['width']:.0f} px) overflows the {vw} px screen")
        if m["page_scroll_width"] > vw:
            out.append(f"the page scrolls sideways: {m['page_scroll_width']} px in {vw} px")
        return out


class _DevTools:
    def __init__(self, ws: _WebSocket) -> None:
        self.ws, self.next_id, self.events = ws, 0, []

    def call(self, method: str, session: str | None = None, **params: Any) -> dict[str, Any]:
        self.next_id += 1
        msg: dict[str, Any] = {"id": self.next_id, "method": method, "params": params}
        if session is not None:
            msg["sessionId"] = session
        self.ws.send_text(json.dumps(msg))
        while True:
            reply = json.loads(self.ws.recv_text())
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return dict(reply.get("result", {}))
            self.events.append(reply)

    def wait_for(self, method: str, deadline: float) -> None:
        seen = [e for e in self.events if e.get("method") == method]
        while not seen:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no {method} event")
            event = json.loads(self.ws.recv_text())
            self.events.append(event)
            seen = [event] if event.get("method") == method else []


def _console_errors(events: list[dict[str, Any]]) -> list[str]:
    out = []
    for e in events:
        p = e.get("params", {})
        if e.get("method") == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            out.append(
                "console."
                + p["type"]
                + ": "
                + " ".join(str(a.get("value", a.get("description", ""))) for a in p.get("args", []))
            )
        elif e.get("method") == "Runtime.exceptionThrown":
            d = p.get("exceptionDetails", {})
            out.append("uncaught: " + str(d.get("exception", {}).get("description", d.get("text"))))
        elif e.get("method") == "Log.entryAdded" and p.get("entry", {}).get("level") == "error":
            out.append("log: " + str(p["entry"].get("text")) + " " + str(p["entry"].get("url", "")))
    return out


def _devtools_url(proc: subprocess.Popen[str], timeout_s: float, lines: list[str]) -> str:
    """Read Chromium's stderr until it names its DevTools WebSocket; keep draining it after."""
    found: list[str] = []
    ready = threading.Event()

    def drain() -> None:
        assert proc.stderr is not None
        for line in proc.stderr:
            lines.append(line.rstrip())
            if not found and line.startswith("DevTools listening on "):
                found.append(line.split(" on ", 1)[1].strip())
                ready.set()
        ready.set()

    threading.Thread(target=drain, daemon=True).start()
    if not ready.wait(timeout_s) or not found:
        raise RuntimeError("Chromium did not open DevTools:\n" + "\n".join(lines[-20:]))
    return found[0]


def inspect_page(page: Path, timeout_s: float = 60.0) -> PageReport:
    """Open ``page`` in headless Chromium at 1366 × 900 and report what a reader meets."""
    exe = chromium_or_skip()
    lines: list[str] = []
    # Chromium's helper processes can still write into the profile after the browser exits (CI
    # once failed removing it: "Directory not empty: 'Default'"): the browser runs in its own
    # process group, which is ended whole, and a file a straggler leaves does not fail the test
    with tempfile.TemporaryDirectory(
        prefix="cosim-chromium-", ignore_cleanup_errors=True
    ) as profile:
        proc = subprocess.Popen(
            [exe, *_FLAGS, f"--user-data-dir={profile}", "about:blank"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        try:
            ws = _WebSocket(_devtools_url(proc, timeout_s, lines), timeout_s)
            try:
                cdp = _DevTools(ws)
                target = cdp.call("Target.createTarget", url="about:blank")["targetId"]
                s = cdp.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
                for domain in ("Page", "Runtime", "Log"):
                    cdp.call(f"{domain}.enable", s)
                cdp.call(
                    "Emulation.setDeviceMetricsOverride",
                    s,
                    width=WIDTH_PX,
                    height=HEIGHT_PX,
                    deviceScaleFactor=1,
                    mobile=False,
                )
                cdp.call("Page.navigate", s, url=Path(page).resolve().as_uri())
                cdp.wait_for("Page.loadEventFired", time.monotonic() + timeout_s)
                measured = cdp.call(
                    "Runtime.evaluate", s, expression=_MEASURE_JS, returnByValue=True
                )
                shot = cdp.call("Page.captureScreenshot", s, format="png")
                return PageReport(
                    measured["result"]["value"],
                    _console_errors(cdp.events),
                    base64.b64decode(shot["data"]),
                    [str(e.get("method")) for e in cdp.events],
                )
            finally:
                ws.close()
        finally:
            _end_group(proc)


def _end_group(proc: subprocess.Popen[str]) -> None:
    """End the browser and every process of its group: SIGTERM, then SIGKILL after 10 s."""
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:  # the whole group has gone
            pass
        try:
            proc.wait(timeout=10)
            return
        except subprocess.TimeoutExpired:
            continue
