"""Debian's headless Chromium running chrome://dino, driven through Selenium.

Selenium launches the browser; each step is then one round trip over the DevTools
websocket of the page (or over Selenium's execute_script, the plain fallback).
"""
from __future__ import annotations

import base64
import json
import os
import shutil
import tempfile
import urllib.request
from importlib import resources
from pathlib import Path

import numpy as np
import websocket
from selenium import webdriver
from selenium.common.exceptions import WebDriverException
from selenium.webdriver.chrome.service import Service

CHROMIUM = os.environ.get("DINO_CHROMIUM", "/usr/bin/chromium")
CHROMEDRIVER = os.environ.get("DINO_CHROMEDRIVER", "/usr/bin/chromedriver")
INSTALL_HINT = "install them with 'apt-get install -y chromium chromium-driver'"
FLAGS = (
    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run", "--mute-audio", "--window-size=1280,800",
)
INTRO_FRAMES = 600  # at most this many virtual frames for the first episode's intro
TRANSPORTS = ("websocket", "selenium")
HARNESS = resources.files(__package__).joinpath("harness.js").read_text()


class BrowserMissing(RuntimeError):
    pass


class BrowserDied(RuntimeError):
    pass


def check_installed() -> None:
    for path, what in ((CHROMIUM, "chromium"), (CHROMEDRIVER, "chromedriver")):
        if not (Path(path).is_file() and os.access(path, os.X_OK)) and not shutil.which(path):
            raise BrowserMissing(f"{what} not found at {path}; {INSTALL_HINT}")


class _DevTools:
    """A minimal DevTools client on the page's own websocket."""

    def __init__(self, debugger_address: str) -> None:
        with urllib.request.urlopen(f"http://{debugger_address}/json/list", timeout=10) as resp:
            targets = json.load(resp)
        page = next(t for t in targets if t.get("type") == "page")
        # Without skip_utf8_validation a 100 KB reply costs ~20 ms instead of ~2 ms.
        self._ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=30,
                                               skip_utf8_validation=True, suppress_origin=True)
        self._id = 0

    def evaluate(self, expression: str):
        self._id += 1
        self._ws.send(json.dumps({"id": self._id, "method": "Runtime.evaluate",
                                  "params": {"expression": expression, "returnByValue": True}}))
        while True:
            reply = json.loads(self._ws.recv())
            if reply.get("id") == self._id:
                break
        if "error" in reply:
            raise BrowserDied(f"DevTools error: {reply['error']}")
        result = reply["result"]
        if "exceptionDetails" in result:
            raise RuntimeError(f"page script failed: {result['exceptionDetails'].get('text')}")
        return result["result"].get("value")

    def close(self) -> None:
        self._ws.close()


class DinoBrowser:
    """One headless Chromium with the game loaded and the stepping harness installed."""

    def __init__(self, transport: str = "websocket") -> None:
        if transport not in TRANSPORTS:
            raise ValueError(f"unknown transport {transport!r}; choose one of {TRANSPORTS}")
        check_installed()
        self.transport = transport
        self._profile = tempfile.mkdtemp(prefix="dino-chromium-")
        options = webdriver.ChromeOptions()
        options.binary_location = CHROMIUM
        for flag in FLAGS:
            options.add_argument(flag)
        options.add_argument(f"--user-data-dir={self._profile}")
        try:
            self.driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
        except WebDriverException as exc:
            shutil.rmtree(self._profile, ignore_errors=True)
            raise BrowserDied(f"chromium failed to start: {exc.msg}") from None
        self._devtools = None
        try:
            try:
                self.driver.get("chrome://dino")
            except WebDriverException:
                pass  # net::ERR_INTERNET_DISCONNECTED is raised, yet the game has loaded
            if transport == "websocket":
                address = self.driver.capabilities["goog:chromeOptions"]["debuggerAddress"]
                self._devtools = _DevTools(address)
            self._eval(HARNESS)
            cfg = self._eval("__dino.config()")
        except Exception:
            self.close()
            raise
        self.width, self.height = cfg["width"], cfg["height"]
        self.game_config = cfg

    def _eval(self, expression: str):
        try:
            if self._devtools is not None:
                return self._devtools.evaluate(expression)
            return self.driver.execute_script("return " + expression)
        except (websocket.WebSocketException, ConnectionError, OSError, WebDriverException) as exc:
            raise BrowserDied(f"browser connection lost: {exc}") from None

    def reset(self, seed: int) -> list:
        return self._eval(f"__dino.reset({int(seed)}, {INTRO_FRAMES})")

    def step(self, action: int, frames: int, with_frame: bool = True) -> list:
        return self._eval(f"__dino.step({int(action)}, {int(frames)}, {'true' if with_frame else 'false'})")

    def unpack_frame(self, packed_b64: str) -> np.ndarray:
        """The canvas's alpha channel as a (height, width) uint8 picture of 0 and 255."""
        bits = np.unpackbits(np.frombuffer(base64.b64decode(packed_b64), dtype=np.uint8))
        return (bits.reshape(self.height, self.width) * np.uint8(255))

    def browser_pid(self) -> int | None:
        """The pid of chromium's main process (for tests that kill it)."""
        import psutil  # noqa: PLC0415 - tests only
        service = psutil.Process(self.driver.service.process.pid)
        kids = [p for p in service.children() if "chrom" in p.name()]
        return kids[0].pid if kids else None

    def close(self) -> None:
        if self._devtools is not None:
            try:
                self._devtools.close()
            except Exception:
                pass
            self._devtools = None
        try:
            self.driver.quit()
        except Exception:
            pass
        shutil.rmtree(self._profile, ignore_errors=True)
