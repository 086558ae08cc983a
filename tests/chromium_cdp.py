"""Load a page in headless Chromium and report what a reader's browser would see.

A small client of the Chrome DevTools protocol over ``--remote-debugging-pipe``
(JSON messages separated by NUL bytes on file descriptors 3 and 4), so no
websocket library or driver binary is needed: only the Debian ``chromium``
package. Used by ``tests/test_report_browser.py``; also a command that makes
the README's screenshot:

    python tests/chromium_cdp.py out/report.html docs/report.png [WIDTH HEIGHT [ANCHOR]]
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["PageLoad", "load_page", "CHROMIUM_FLAGS"]

#: Flags for a headless run as root on a CI machine: no sandbox (root), no GPU,
#: nothing that talks to the network on its own, a fresh profile (added per run).
CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--disable-extensions", "--disable-default-apps", "--mute-audio", "--hide-scrollbars",
)

# Waits until every image has been decoded; per image [naturalWidth, naturalHeight, alt].
_IMAGES_JS = """Promise.all(Array.from(document.images).map(img =>
    img.decode().then(() => [img.naturalWidth, img.naturalHeight, img.alt],
                      () => [0, 0, img.alt])))"""


@dataclass
class PageLoad:
    """What loading the page produced.

    Attributes
    ----------
    images : list of (int, int, str)
        ``naturalWidth``, ``naturalHeight`` (px, 0 when not decoded) and ``alt`` of every image.
    errors : list of str
        Console errors, uncaught exceptions and error log entries.
    requests : list of str
        URL of every network request the page made.
    title : str
    screenshot : bytes
        PNG of the top of the page at the viewport size.
    values : dict
        Name -> value (JSON) of each expression passed as ``evaluate``, evaluated after the load.
    """

    images: list = field(default_factory=list)
    errors: list = field(default_factory=list)
    requests: list = field(default_factory=list)
    title: str = ""
    screenshot: bytes = b""
    values: dict = field(default_factory=dict)


class _Pipe:
    """Commands and events on the DevTools pipe, with a deadline on every wait."""

    def __init__(self, to_browser: int, from_browser: int, deadline: float):
        self.w, self.r, self.deadline = to_browser, from_browser, deadline
        self.buf = b""
        self.next_id = 0
        self.events: list[dict] = []

    def _read_message(self) -> dict:
        while b"\0" not in self.buf:
            left = self.deadline - time.monotonic()
            if left <= 0 or not select.select([self.r], [], [], left)[0]:
                raise TimeoutError("chromium did not answer in time")
            chunk = os.read(self.r, 1 << 20)
            if not chunk:
                raise RuntimeError("chromium closed the DevTools pipe")
            self.buf += chunk
        msg, self.buf = self.buf.split(b"\0", 1)
        return json.loads(msg)

    def call(self, method: str, session: str | None = None, **params) -> dict:
        self.next_id += 1
        msg = {"id": self.next_id, "method": method, "params": params}
        if session:
            msg["sessionId"] = session
        os.write(self.w, json.dumps(msg).encode() + b"\0")
        while True:
            reply = self._read_message()
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def wait_event(self, method: str) -> dict:
        for k, ev in enumerate(self.events):
            if ev.get("method") == method:
                return self.events.pop(k)
        while True:
            ev = self._read_message()
            if ev.get("method") == method:
                return ev
            self.events.append(ev)


def _errors(events) -> list[str]:
    out = []
    for ev in events:
        method, p = ev.get("method"), ev.get("params", {})
        if method == "Runtime.exceptionThrown":
            out.append(f"exception: {p['exceptionDetails'].get('text')}")
        elif method == "Runtime.consoleAPICalled" and p.get("type") in ("error", "assert"):
            out.append("console." + p["type"] + ": " + " ".join(str(a.get("value", a.get("description")))
                                                            for a in p.get("args", [])))
        elif method == "Log.entryAdded" and p["entry"].get("level") == "error":
            out.append(f"log: {p['entry'].get('text')} ({p['entry'].get('url', '')})")
    return out


def _high(fd: int) -> int:
    """``fd`` moved to a number >= 10, so the child's redirections to 3 and 4 cannot clobber it."""
    new = fcntl.fcntl(fd, fcntl.F_DUPFD, 10)
    os.close(fd)
    return new


def load_page(chromium: str, path, width: int = 1280, height: int = 2000, timeout: float = 90.0,
              anchor: str | None = None, evaluate: dict | None = None) -> PageLoad:
    """Open ``path`` (a local HTML file) in a fresh headless Chromium and inspect it.

    Parameters
    ----------
    chromium : str
        The browser executable.
    path : path
        HTML file.
    width, height : int
        Viewport of the screenshot, CSS px.
    timeout : float
        Seconds for the whole run, after which it fails.
    anchor : str, optional
        Id of the element at the top of the screenshot (default: the top of the page).
    evaluate : dict, optional
        Name -> JavaScript expression, evaluated in the loaded page (after the
        images decoded); the values (returned by value, so JSON) are in
        ``PageLoad.values``. An expression that throws raises RuntimeError.
    """
    url = Path(path).resolve().as_uri()
    profile = tempfile.mkdtemp(prefix="calib-chromium-")
    to_r, to_w = os.pipe()
    from_r, from_w = os.pipe()
    to_r, from_w = _high(to_r), _high(from_w)
    # The browser reads commands on fd 3 and writes on fd 4; bash's
    # redirections put the pipe ends there whatever their numbers here.
    cmd = (f'exec "$0" {" ".join(CHROMIUM_FLAGS)} --user-data-dir="$1" --remote-debugging-pipe '
           f'about:blank 3<&{to_r} 4>&{from_w} {to_r}<&- {from_w}>&-')
    proc = subprocess.Popen([shutil.which("bash") or "/bin/bash", "-c", cmd, chromium, profile], pass_fds=(to_r, from_w),
                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(to_r)
    os.close(from_w)
    pipe = _Pipe(to_w, from_r, time.monotonic() + timeout)
    try:
        target = pipe.call("Target.createTarget", url="about:blank")["targetId"]
        session = pipe.call("Target.attachToTarget", targetId=target, flatten=True)["sessionId"]
        for domain in ("Runtime", "Log", "Page", "Network"):
            pipe.call(f"{domain}.enable", session)
        pipe.call("Emulation.setDeviceMetricsOverride", session, width=width, height=height,
                  deviceScaleFactor=1, mobile=False)
        pipe.call("Page.navigate", session, url=url)
        pipe.wait_event("Page.loadEventFired")
        images = pipe.call("Runtime.evaluate", session, expression=_IMAGES_JS, awaitPromise=True,
                           returnByValue=True)["result"]["value"]
        title = pipe.call("Runtime.evaluate", session, expression="document.title",
                          returnByValue=True)["result"]["value"]
        values = {}
        for name, expression in (evaluate or {}).items():
            got = pipe.call("Runtime.evaluate", session, expression=expression, returnByValue=True)
            if "exceptionDetails" in got:
                raise RuntimeError(f"{name}: {got['exceptionDetails'].get('exception', {}).get('description')}")
            values[name] = got["result"].get("value")
        clip = {}
        if anchor is not None:
            top = pipe.call("Runtime.evaluate", session, returnByValue=True, expression=(
                f"document.getElementById({json.dumps(anchor)}).getBoundingClientRect().top + window.scrollY"
            ))["result"]["value"]
            clip = {"clip": {"x": 0, "y": top, "width": width, "height": height, "scale": 1},
                    "captureBeyondViewport": True}
        shot = base64.b64decode(pipe.call("Page.captureScreenshot", session, format="png", **clip)["data"])
        requests = [ev["params"]["request"]["url"] for ev in pipe.events
                    if ev.get("method") == "Network.requestWillBeSent"]
        result = PageLoad(images=[tuple(i) for i in images], errors=_errors(pipe.events), requests=requests,
                          title=title, screenshot=shot, values=values)
        try:
            pipe.call("Browser.close")
        except (RuntimeError, TimeoutError):
            pass  # closing races with the pipe going away
        return result
    finally:
        os.close(to_w)
        os.close(from_r)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        shutil.rmtree(profile, ignore_errors=True)


if __name__ == "__main__":
    if len(sys.argv) not in (3, 5, 6):
        sys.exit("usage: python tests/chromium_cdp.py PAGE.html SHOT.png [WIDTH HEIGHT [ANCHOR]]")
    exe = shutil.which("chromium") or sys.exit("chromium not found")
    size = (int(sys.argv[3]), int(sys.argv[4])) if len(sys.argv) >= 5 else (1280, 2000)
    page = load_page(exe, sys.argv[1], *size, anchor=sys.argv[5] if len(sys.argv) == 6 else None)
    Path(sys.argv[2]).write_bytes(page.screenshot)
    print(f"{len(page.images)} images, all decoded: {all(w > 0 for w, _, _ in page.images)}; "
          f"errors: {page.errors or 'none'}; screenshot {sys.argv[2]}")
