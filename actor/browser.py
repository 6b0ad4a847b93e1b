"""Debian's headless Chromium running chrome://dino, driven through Selenium.

Selenium launches the browser; each step is then one round trip over the DevTools
websocket that chromedriver already opened (or over Selenium's execute_script, the
plain fallback): apply the action, advance K frames, return the state and the frame.
"""
from __future__ import annotations

import base64
import json
import os
import shutil
import signal
import tempfile
import time
import urllib.request
from importlib import resources
from pathlib import Path
from typing import Literal, get_args

import numpy as np
import websocket
from selenium import webdriver
from selenium.common.exceptions import WebDriverException
from selenium.webdriver.chrome.service import Service

from .settings import Transport

CHROMIUM = os.environ.get("DINO_CHROMIUM", "/usr/bin/chromium")
CHROMEDRIVER = os.environ.get("DINO_CHROMEDRIVER", "/usr/bin/chromedriver")
INSTALL_HINT = "install them with 'apt-get install -y chromium chromium-driver'"
FLAGS = (
    "--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--no-first-run", "--mute-audio", "--window-size=1280,800",
)
INTRO_FRAMES = 600  # at most this many virtual frames for the first episode's intro
TRANSPORTS = get_args(Transport)
Clock = Literal["stepped", "realtime"]
CLOCKS = get_args(Clock)
HARNESS = resources.files(__package__).joinpath("harness.js").read_text()
STEP_TIMEOUT_S = 20.0  # a page that does not answer a step in this long counts as dead
REALTIME_START_S = 10.0  # the real-time intro (a CSS animation) must end within this


class BrowserMissing(RuntimeError):
    pass


class BrowserDied(RuntimeError):
    pass


def check_installed() -> None:
    for path, what in ((CHROMIUM, "chromium"), (CHROMEDRIVER, "chromedriver")):
        if not (Path(path).is_file() and os.access(path, os.X_OK)) and not shutil.which(path):
            raise BrowserMissing(f"{what} not found at {path}; {INSTALL_HINT}")


def unpack_frame(encoded: str, height: int, width: int) -> np.ndarray:
    """A frame as the harness encodes it -> a (height, width) uint8 picture of 0 and 255."""
    kind, body = encoded[0], encoded[1:]
    if kind == "s":
        index_b64, value_b64 = body.split(",")
        packed = np.zeros(height * width // 8, np.uint8)
        packed[np.frombuffer(base64.b64decode(index_b64), "<u2")] = np.frombuffer(
            base64.b64decode(value_b64), np.uint8)
    elif kind == "b":
        packed = np.frombuffer(base64.b64decode(body), np.uint8)
    else:
        raise ValueError(f"unknown frame encoding {kind!r}")
    bits = np.unpackbits(packed).reshape(height, width)
    bits *= np.uint8(255)
    return bits


def _processes_of(profile: str) -> list[int]:
    """Every living process whose command line names ``profile`` (Linux /proc).

    Each Chromium process, helpers included, carries the browser's own --user-data-dir,
    so this finds them all, even those orphaned by a crash of their parent.
    """
    mark = f"--user-data-dir={profile}".encode()
    pids = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                if mark in (entry / "cmdline").read_bytes():
                    pids.append(int(entry.name))
            except OSError:
                continue
    return pids


def _kill(pids: list[int]) -> None:
    for pid in pids:
        try:
            os.kill(pid, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass


class _DevTools:
    """A minimal DevTools client on the page's own websocket."""

    def __init__(self, debugger_address: str) -> None:
        with urllib.request.urlopen(f"http://{debugger_address}/json/list", timeout=10) as resp:
            targets = json.load(resp)
        page = next(t for t in targets if t.get("type") == "page")
        # Without skip_utf8_validation a 100 KB reply costs ~20 ms instead of ~2 ms.
        self._ws = websocket.create_connection(page["webSocketDebuggerUrl"], timeout=STEP_TIMEOUT_S,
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
            details = result["exceptionDetails"]
            text = details.get("exception", {}).get("description") or details.get("text")
            if "__dino is not defined" in str(text):  # the page was reloaded or replaced
                raise BrowserDied(f"the page lost the harness: {text}")
            raise RuntimeError(f"page script failed: {text}")
        return result["result"].get("value")

    def close(self) -> None:
        self._ws.close()


class DinoBrowser:
    """One headless Chromium with the game loaded and the harness installed.

    ``region`` (x, y, w, h) is the rectangle of the canvas that frames hold (None: all).
    """

    def __init__(self, transport: str = "websocket", clock: str = "stepped",
                 region: tuple[int, int, int, int] | None = None) -> None:
        if transport not in TRANSPORTS:
            raise ValueError(f"unknown transport {transport!r}; choose one of {TRANSPORTS}")
        if clock not in CLOCKS:
            raise ValueError(f"unknown clock {clock!r}; choose one of {CLOCKS}")
        check_installed()
        self.transport = transport
        self.clock = clock
        self._profile = tempfile.mkdtemp(prefix="dino-chromium-")
        self._devtools: _DevTools | None = None
        options = webdriver.ChromeOptions()
        options.binary_location = CHROMIUM
        for flag in FLAGS:
            options.add_argument(flag)
        options.add_argument(f"--user-data-dir={self._profile}")
        try:
            self.driver = webdriver.Chrome(options=options, service=Service(CHROMEDRIVER))
        except WebDriverException as exc:
            _kill(_processes_of(self._profile))
            shutil.rmtree(self._profile, ignore_errors=True)
            raise BrowserDied(f"chromium failed to start: {exc.msg}") from None
        try:
            self._driver_process = self.driver.service.process
            try:
                self.driver.get("chrome://dino")
            except WebDriverException:
                pass  # net::ERR_INTERNET_DISCONNECTED is raised, yet the game has loaded
            if transport == "websocket":
                address = self.driver.capabilities["goog:chromeOptions"]["debuggerAddress"]
                self._devtools = _DevTools(address)
            opts = {"clock": clock, "region": list(region) if region else None}
            cfg = self._eval(f"({HARNESS})({json.dumps(opts)})")
        except Exception:
            self.close()
            raise
        self.width, self.height = cfg["width"], cfg["height"]
        self.region = tuple(cfg["region"])
        self.game_config = cfg

    def _eval(self, expression: str):
        if self._driver_process.poll() is not None:
            raise BrowserDied(f"chromedriver exited with status {self._driver_process.returncode}")
        try:
            if self._devtools is not None:
                return self._devtools.evaluate(expression)
            return self.driver.execute_script("return " + expression)
        except (websocket.WebSocketException, ConnectionError, OSError, WebDriverException) as exc:
            raise BrowserDied(f"browser connection lost: {type(exc).__name__}: {exc}") from None

    def reset(self, seed: int) -> list:
        """Start a new episode with the game's random numbers seeded by ``seed``."""
        expression = f"__dino.reset({int(seed)}, {INTRO_FRAMES})"
        state = self._eval(expression)
        deadline = time.monotonic() + REALTIME_START_S
        while state is None:  # the real-time intro is still playing
            if time.monotonic() > deadline:
                raise BrowserDied("the game did not start")
            time.sleep(0.05)
            state = self._eval(expression)
        return state

    def step(self, action: int, frames: int, with_frame: bool = True) -> list:
        return self._eval(f"__dino.step({int(action)}, {int(frames)}, {'true' if with_frame else 'false'})")

    def state(self, with_frame: bool = True) -> list:
        return self._eval(f"__dino.state({'true' if with_frame else 'false'})")

    def unpack_frame(self, encoded: str) -> np.ndarray:
        """A frame -> the region's alpha channel, (h, w) uint8 of 0 and 255."""
        return unpack_frame(encoded, self.region[3], self.region[2])

    def driver_pid(self) -> int:
        return self._driver_process.pid

    def browser_pid(self) -> int | None:
        """The pid of chromium's main process (the one chromedriver started)."""
        mine = set(_processes_of(self._profile))
        for entry in Path("/proc").iterdir():
            if entry.name.isdigit() and int(entry.name) in mine:
                stat = (entry / "stat").read_text()
                if int(stat[stat.rfind(")") + 2:].split()[1]) == self._driver_process.pid:
                    return int(entry.name)
        return None

    def close(self) -> None:
        if self._devtools is not None:
            try:
                self._devtools.close()
            except Exception:
                pass
            self._devtools = None
        driver = getattr(self, "driver", None)
        if driver is not None and driver.service.process.poll() is None:
            try:
                driver.quit()
            except Exception:
                pass
        # Whatever chromedriver could not stop (it died, or chromium hung or lost its
        # main process) is killed here.
        _kill(_processes_of(self._profile))
        if driver is not None:
            try:
                driver.service.process.kill()
                driver.service.process.wait(timeout=5)
            except Exception:
                pass
        shutil.rmtree(self._profile, ignore_errors=True)
