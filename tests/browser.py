"""Headless Chromium driven over its DevTools protocol: load a page, wait, take screenshots.

A test helper for pages whose content is drawn by WebAssembly into a canvas (rerun's web
viewer): `chromium --screenshot` shoots when the page's load event fires, which for such a
page is its loading screen, so here the page is loaded and shot again every few seconds,
real time, until the caller's check accepts a shot.
"""

from __future__ import annotations

import base64
import io
import json
import os
import re
import shutil
import signal
import subprocess
import tempfile
import time
import urllib.request

CHROMIUM = next((p for p in (shutil.which(n) for n in ("chromium", "chromium-browser", "google-chrome")) if p), None)
# software WebGL (SwiftShader): a headless machine has no GPU
FLAGS = ["--headless=new", "--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader",
         "--no-first-run", "--no-default-browser-check", "--window-size=1400,900", "--remote-debugging-port=0",
         # a headless page counts as hidden: without these its frames (and rerun's ingestion, done
         # a frame at a time) are throttled to a crawl
         "--disable-background-timer-throttling", "--disable-renderer-backgrounding",
         "--disable-backgrounding-occluded-windows"]


class Browser:
    def __init__(self):
        import websockets.sync.client as ws_client
        self._ws_client = ws_client
        self._profile = tempfile.TemporaryDirectory(prefix="tenslab-chromium-")
        # its own process group: closing ends its renderer and GPU processes too, which otherwise
        # still write into the profile while it is removed (CI met "Directory not empty")
        self.process = subprocess.Popen([CHROMIUM, *FLAGS, f"--user-data-dir={self._profile.name}", "about:blank"],
                                        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                        start_new_session=True)
        self.port = self._devtools_port()
        self._id = 0
        self.console: list[str] = []  # the page's console messages and errors, for a failure's report

    def _devtools_port(self, timeout: float = 30.0) -> int:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            line = self.process.stderr.readline()
            found = re.search(r"DevTools listening on ws://[^:]+:(\d+)/", line)
            if found:
                return int(found.group(1))
            if not line and self.process.poll() is not None:
                break
        raise RuntimeError("chromium did not start its DevTools server")

    def shots(self, url: str, *, every: float = 3.0, seconds: float = 90.0):
        """Load `url` and yield (elapsed s, PIL image) every `every` s for up to `seconds` s."""
        from PIL import Image
        page = json.loads(urllib.request.urlopen(f"http://127.0.0.1:{self.port}/json/list", timeout=10).read())
        target = next(t for t in page if t["type"] == "page")
        with self._ws_client.connect(target["webSocketDebuggerUrl"], max_size=2**26) as ws:
            self._call(ws, "Runtime.enable")
            self._call(ws, "Log.enable")
            self._call(ws, "Emulation.setFocusEmulationEnabled", enabled=True)
            self._call(ws, "Page.navigate", url=url)
            start = time.monotonic()
            while time.monotonic() - start < seconds:
                time.sleep(every)
                png = base64.b64decode(self._call(ws, "Page.captureScreenshot", format="png")["data"])
                yield time.monotonic() - start, Image.open(io.BytesIO(png)).convert("RGB")

    def _call(self, ws, method: str, **params) -> dict:
        self._id += 1
        ws.send(json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            reply = json.loads(ws.recv(timeout=60))
            if reply.get("method") in ("Runtime.consoleAPICalled", "Log.entryAdded", "Runtime.exceptionThrown"):
                self.console.append(json.dumps(reply["params"])[:300])
            if reply.get("id") == self._id:
                if "error" in reply:
                    raise RuntimeError(f"{method}: {reply['error']}")
                return reply["result"]

    def close(self) -> None:
        group = os.getpgid(self.process.pid)
        os.killpg(group, signal.SIGTERM)
        try:
            self.process.wait(10)
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(group, signal.SIGKILL)  # whatever of the group is left
        except ProcessLookupError:
            pass  # all of it had ended
        self.process.wait(10)
        self._profile.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def colourful_fraction(image, saturation: float = 0.45, value: float = 0.35) -> float:
    """The share of pixels with a saturated colour: rerun's UI is greys, its loading screen dark
    with white text, so saturated pixels are the data drawn (plot series, the robot's cables)."""
    import numpy as np
    hsv = np.asarray(image.convert("HSV"), dtype=float) / 255.0
    return float(((hsv[..., 1] > saturation) & (hsv[..., 2] > value)).mean())
