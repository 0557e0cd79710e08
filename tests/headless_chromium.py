"""Headless Chromium driven over the DevTools protocol: open a page, run JavaScript, take screenshots.

Screenshots are polled (`Chromium.wait_for`) instead of taken once after a fixed virtual-time budget: a
software-WebGL page on a busy machine may need seconds to draw, and the websocket that feeds viser's page
does not hold virtual time back. Needs ``chromium`` on the PATH and the ``websockets`` package (a viser
dependency). Used by tests/test_view.py and scripts/view_screenshots.py.
"""

from __future__ import annotations

import base64
import io
import itertools
import json
import queue
import re
import shutil
import subprocess
import tempfile
import threading
import time
import urllib.request
from collections.abc import Callable
from pathlib import Path

import numpy as np
from PIL import Image

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = [
    "--headless=new",
    "--no-sandbox",
    "--disable-gpu",
    "--use-angle=swiftshader",  # software WebGL: works without a GPU or a display
    "--enable-unsafe-swiftshader",
    "--no-first-run",
    "--no-default-browser-check",
    "--remote-debugging-port=0",
]


class Chromium:
    """``with Chromium(800, 600) as browser: browser.open(url); image = browser.wait_for(check)``."""

    def __init__(self, width: int = 800, height: int = 600, startup_timeout: float = 30.0) -> None:
        if CHROMIUM is None:
            raise RuntimeError("chromium is not installed")
        from websockets.sync.client import connect

        self.width, self.height = width, height
        self._profile = tempfile.mkdtemp(prefix="logs-chromium-")
        argv = [CHROMIUM, *FLAGS, f"--user-data-dir={self._profile}", f"--window-size={width},{height}"]
        self._proc = subprocess.Popen(
            [*argv, "about:blank"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._drain, args=(lines,), daemon=True).start()
        deadline = time.time() + startup_timeout
        port = None
        while port is None:
            try:
                line = lines.get(timeout=max(0.1, deadline - time.time()))
            except queue.Empty:
                self.close()
                raise RuntimeError("chromium did not start its DevTools server") from None
            m = re.search(r"DevTools listening on ws://[^:]+:(\d+)/", line)
            port = int(m.group(1)) if m else None
        for _ in range(100):
            with urllib.request.urlopen(f"http://127.0.0.1:{port}/json/list", timeout=5) as r:
                pages = [t for t in json.load(r) if t.get("type") == "page"]
            if pages:
                break
            time.sleep(0.1)
        self._ws = connect(pages[0]["webSocketDebuggerUrl"], max_size=None, open_timeout=10)
        self._ids = itertools.count(1)
        self._events: list[str | None] = []
        self.console: list[str] = []  # uncaught exceptions of the page
        self.call("Runtime.enable")
        self.call("Page.enable")
        self.call(
            "Emulation.setDeviceMetricsOverride",
            width=width,
            height=height,
            deviceScaleFactor=1,
            mobile=False,
        )

    def _drain(self, lines: queue.Queue[str]) -> None:
        for line in self._proc.stderr:
            lines.put(line)

    def _receive(self, deadline: float) -> dict:
        message = json.loads(self._ws.recv(timeout=max(0.1, deadline - time.time())))
        if message.get("method") == "Runtime.exceptionThrown":
            self.console.append(json.dumps(message["params"].get("exceptionDetails", {}))[:500])
        self._events.append(message.get("method"))
        return message

    def call(self, method: str, timeout: float = 30.0, **params: object) -> dict:
        """One DevTools command; returns its result (events arriving meanwhile are noted)."""
        i = next(self._ids)
        self._ws.send(json.dumps({"id": i, "method": method, "params": params}))
        deadline = time.time() + timeout
        while True:
            message = self._receive(deadline)
            if message.get("id") == i:
                if "error" in message:
                    raise RuntimeError(f"{method}: {message['error']}")
                return message.get("result", {})

    def open(self, url: str, timeout: float = 30.0) -> None:
        """Navigate to ``url`` and wait for its load event."""
        self._events = []
        self.call("Page.navigate", url=url)
        deadline = time.time() + timeout
        while "Page.loadEventFired" not in self._events:
            self._receive(deadline)

    def evaluate(self, expression: str) -> object:
        result = self.call("Runtime.evaluate", expression=expression, returnByValue=True)
        return result.get("result", {}).get("value")

    def screenshot(self) -> np.ndarray:
        """The page as uint8 RGB [height, width, 3]."""
        data = self.call("Page.captureScreenshot", format="png")["data"]
        with Image.open(io.BytesIO(base64.b64decode(data))) as image:
            return np.asarray(image.convert("RGB"))

    def wait_for(
        self, check: Callable[[np.ndarray], bool], timeout: float = 45.0, interval: float = 1.0
    ) -> tuple[np.ndarray, bool]:
        """Screenshots every ``interval`` seconds until ``check(image)``; (last image, whether it passed)."""
        deadline = time.time() + timeout
        while True:
            image = self.screenshot()
            if check(image):
                return image, True
            if time.time() > deadline:
                return image, False
            time.sleep(interval)

    def close(self) -> None:
        ws = getattr(self, "_ws", None)
        if ws is not None:
            ws.close()
        self._proc.terminate()
        try:
            self._proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        shutil.rmtree(self._profile, ignore_errors=True)

    def __enter__(self) -> Chromium:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def save_png(image: np.ndarray, path: str | Path) -> None:
    Image.fromarray(image).save(path, optimize=True)
