"""The report as a user sees it: a headless Chromium opens the HTML file offline, and the DevTools
protocol (over a websocket, ``websocket-client``) says what the page did: console errors and
uncaught exceptions, every network request it tried, whether every image decoded and every
interactive plot drew, and a screenshot of each ``<section>``.

Chromium is Debian's ``chromium`` package (:func:`find_chromium`); the flags are those that work
headless as root in a container (no sandbox, no GPU, no background networking), with a fresh
profile folder per run.
"""

from __future__ import annotations

import base64
import json
import re
import shutil
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

CHROMIUM_FLAGS = (
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
    "--disable-component-update", "--disable-sync", "--hide-scrollbars", "--mute-audio",
)
VIEWPORT = (1280, 900)
PLOT_SELECTOR = ".js-plotly-plot"  # the class plotly gives a div once it has drawn into it


@dataclass
class PageCheck:
    """What the page did (module docstring). ``requests``: URLs other than file: and data: the
    page asked for; ``screenshots``: PNG bytes per section id; ``seconds``: from navigation until
    every plot had drawn (or the timeout)."""

    console_errors: list[str] = field(default_factory=list)
    exceptions: list[str] = field(default_factory=list)
    requests: list[str] = field(default_factory=list)
    images: int = 0
    images_rendered: int = 0
    plots: int = 0
    plots_rendered: int = 0
    sections: list[str] = field(default_factory=list)
    screenshots: dict[str, bytes] = field(default_factory=dict)
    seconds: float = 0.0
    version: str = ""


def find_chromium() -> str | None:
    """The Chromium executable on PATH (Debian's ``chromium``), or None."""
    for name in ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable"):
        path = shutil.which(name)
        if path:
            return path
    return None


class _DevTools:
    """A minimal synchronous DevTools client on one page session."""

    def __init__(self, url: str, timeout: float):
        import websocket

        self.socket = websocket.create_connection(url, timeout=timeout, suppress_origin=True)
        self.timeout = timeout
        self.next_id = 0
        self.events: list[dict] = []
        self.session: str | None = None

    def send(self, method: str, params: dict | None = None, session: bool = True) -> dict:
        self.next_id += 1
        message = {"id": self.next_id, "method": method, "params": params or {}}
        if session and self.session is not None:
            message["sessionId"] = self.session
        self.socket.settimeout(self.timeout)
        self.socket.send(json.dumps(message))
        while True:
            reply = json.loads(self.socket.recv())
            if reply.get("id") == self.next_id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply.get("result", {})
            self.events.append(reply)

    def evaluate(self, expression: str):
        result = self.send("Runtime.evaluate", {"expression": expression, "returnByValue": True, "awaitPromise": True})
        return result.get("result", {}).get("value")

    def pump(self, seconds: float) -> None:
        """Collect events for a while (the socket's timeout bounds each read)."""
        end = time.monotonic() + seconds
        self.socket.settimeout(0.2)
        while time.monotonic() < end:
            try:
                self.events.append(json.loads(self.socket.recv()))
            except Exception:  # noqa: BLE001  a read timeout: nothing arrived
                pass

    def close(self) -> None:
        self.socket.close()


def check_page(html: Path, chromium: str | None = None, timeout: float = 90.0, screenshots: bool = True) -> PageCheck:
    """Open ``html`` in headless Chromium and report what it did (see :class:`PageCheck`). Raises
    RuntimeError when Chromium is missing or does not start."""
    chromium = chromium or find_chromium()
    if chromium is None:
        raise RuntimeError("no Chromium on PATH (Debian: apt-get install -y chromium)")
    profile = Path(tempfile.mkdtemp(prefix="fgloc-chromium-"))
    process = subprocess.Popen([chromium, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--remote-debugging-port=0", "about:blank"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    check = PageCheck()
    try:
        url = _devtools_url(process, timeout)
        tools = _DevTools(url, timeout)
        check.version = tools.send("Browser.getVersion", session=False).get("product", "")
        target = tools.send("Target.createTarget", {"url": "about:blank"}, session=False)["targetId"]
        tools.session = tools.send("Target.attachToTarget", {"targetId": target, "flatten": True}, session=False)["sessionId"]
        for domain in ("Runtime", "Log", "Network", "Page"):
            tools.send(f"{domain}.enable")
        width, height = VIEWPORT
        tools.send("Emulation.setDeviceMetricsOverride", {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})
        start = time.monotonic()
        tools.send("Page.navigate", {"url": Path(html).resolve().as_uri()})
        loaded = False
        while time.monotonic() - start < timeout:
            tools.pump(0.5)
            loaded = loaded or any(e.get("method") == "Page.loadEventFired" for e in tools.events)
            if loaded:
                plots = tools.evaluate(f"[document.querySelectorAll('{PLOT_SELECTOR}').length, document.querySelectorAll('{PLOT_SELECTOR} .main-svg').length]")
                expected = tools.evaluate("document.querySelectorAll('div.plotly-graph-div').length")
                if plots and expected is not None and plots[0] >= expected and (expected == 0 or plots[1] > 0):
                    break
        check.seconds = time.monotonic() - start
        tools.pump(1.0)  # late errors (plotly draws asynchronously)
        check.images = tools.evaluate("document.images.length")
        check.images_rendered = tools.evaluate("Array.from(document.images).filter(i => i.complete && i.naturalWidth > 0).length")
        check.plots = tools.evaluate("document.querySelectorAll('div.plotly-graph-div').length")
        check.plots_rendered = tools.evaluate(f"Array.from(document.querySelectorAll('div.plotly-graph-div')).filter(d => d.matches('{PLOT_SELECTOR}') && d.querySelector('.main-svg') && d.getBoundingClientRect().height > 100).length")
        check.sections = tools.evaluate("Array.from(document.querySelectorAll('section')).map(s => s.id)") or []
        if screenshots:
            for section in check.sections:
                box = tools.evaluate(f"(() => {{ const r = document.getElementById('{section}').getBoundingClientRect(); return [r.left + window.scrollX, r.top + window.scrollY, r.width, r.height]; }})()")
                clip = {"x": box[0], "y": box[1], "width": max(box[2], 1), "height": max(min(box[3], 6000), 1), "scale": 1}
                shot = tools.send("Page.captureScreenshot", {"format": "png", "clip": clip, "captureBeyondViewport": True})
                check.screenshots[section] = base64.b64decode(shot["data"])
        for event in tools.events:
            method, params = event.get("method"), event.get("params", {})
            if method == "Runtime.consoleAPICalled" and params.get("type") in ("error", "assert"):
                check.console_errors.append(" ".join(str(a.get("value", a.get("description", ""))) for a in params.get("args", [])))
            elif method == "Runtime.exceptionThrown":
                details = params.get("exceptionDetails", {})
                check.exceptions.append(details.get("exception", {}).get("description") or details.get("text", ""))
            elif method == "Log.entryAdded" and params.get("entry", {}).get("level") == "error":
                check.console_errors.append(params["entry"].get("text", ""))
            elif method == "Network.requestWillBeSent":
                request_url = params.get("request", {}).get("url", "")
                if not request_url.startswith(("file:", "data:", "about:")):
                    check.requests.append(request_url)
        tools.close()
    finally:
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
        shutil.rmtree(profile, ignore_errors=True)
    return check


def _devtools_url(process: subprocess.Popen, timeout: float) -> str:
    """The browser's websocket URL from Chromium's 'DevTools listening on ...' line."""
    end = time.monotonic() + timeout
    lines = []
    while time.monotonic() < end:
        line = process.stderr.readline()
        if not line:
            if process.poll() is not None:
                break
            continue
        lines.append(line.strip())
        match = re.search(r"DevTools listening on (ws://\S+)", line)
        if match:
            # Keep reading Chromium's log, or a full pipe would stall it.
            threading.Thread(target=lambda: [None for _ in process.stderr], daemon=True).start()
            return match.group(1)
    raise RuntimeError("Chromium did not start: " + " | ".join(lines[-5:]))
