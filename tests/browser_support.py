"""A real browser for the live view's tests: Debian's chromium + chromedriver, driven by Selenium.

:func:`chromium` starts headless Chromium with a fresh profile and without the
background connections a closed network refuses.  When chromium, chromedriver or
selenium is missing the test is skipped with the reason -- unless the environment
variable ``CI`` is set: CI installs them (``.ci/run``), so there it fails.

:func:`start_view` runs ``cpe view`` in its own interpreter and returns it with
its address; :func:`console_errors` are the page's console messages at level
SEVERE (errors, failed loads, CSP refusals).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from .stream_support import spawn, stop

BROWSER_ARGS = (
    "--headless=new",
    "--no-sandbox",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-gpu",
    "--disable-dev-shm-usage",
    "--window-size=1400,900",
)


def _missing(reason: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"{reason}; CI must run the browser tests (.ci/run installs chromium and chromium-driver)")
    pytest.skip(reason)


def chromium(profile_dir: str | None = None) -> Any:
    """A headless Chromium WebDriver (quit it).  Skips (fails under CI) when unavailable."""
    try:
        from selenium import webdriver
        from selenium.common.exceptions import WebDriverException
        from selenium.webdriver.chrome.options import Options
        from selenium.webdriver.chrome.service import Service
    except ImportError:
        _missing("selenium is not installed (pip install -e '.[test]')")
    binary = shutil.which("chromium") or shutil.which("chromium-browser")
    driver_path = shutil.which("chromedriver")
    if not binary or not driver_path:
        _missing("Debian's chromium and chromium-driver are not installed (apt-get install chromium chromium-driver)")
    opts = Options()
    opts.binary_location = binary
    for a in BROWSER_ARGS:
        opts.add_argument(a)
    opts.add_argument(f"--user-data-dir={profile_dir or tempfile.mkdtemp(prefix='cpe-chromium-')}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    try:
        return webdriver.Chrome(options=opts, service=Service(driver_path))
    except WebDriverException as exc:
        _missing(f"chromium did not start under chromedriver: {exc.msg}")


def console_errors(driver: Any) -> list[str]:
    """The console messages at level SEVERE since the last call."""
    return [e["message"] for e in driver.get_log("browser") if e.get("level") == "SEVERE"]


def wait_for(driver: Any, script: str, timeout: float, step: float = 0.1) -> Any:
    """Run ``script`` (``return ...``) until it returns something truthy; returns it."""
    end = time.monotonic() + timeout
    value = None
    while time.monotonic() < end:
        value = driver.execute_script(script)
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"the page did not satisfy within {timeout:g} s: {script} (last: {value!r})")


def start_view(args: Sequence[str], timeout: float = 20.0):
    """``cpe view ARGS`` in its own interpreter -> (process, url).  The process prints
    ``open URL`` on stderr once it listens."""
    proc = spawn([sys.executable, "-m", "cpe_service", "view", *args])
    end = time.monotonic() + timeout
    said: list[str] = []
    while time.monotonic() < end:
        line = proc.stderr.readline()
        said.append(line)
        if not line:
            if proc.poll() is not None:
                raise AssertionError(f"cpe view exited {proc.returncode}: {''.join(said)}")
            continue
        if "open http" in line:
            url = line.split("open ", 1)[1].split(" ", 1)[0]
            return proc, url
    stop(proc)
    raise AssertionError("cpe view did not print its address")


def artefact_dir(tmp_path_factory: Any) -> Path:
    """Where screenshots go: $CPE_TEST_ARTEFACTS, else a pytest tmp dir (named in the summary)."""
    where = os.environ.get("CPE_TEST_ARTEFACTS")
    path = Path(where) if where else tmp_path_factory.mktemp("view-artefacts")
    path.mkdir(parents=True, exist_ok=True)
    return path


class FirefoxBiDi:
    """Headless Debian firefox-esr driven over WebDriver BiDi (its built-in remote protocol;
    Debian ships no geckodriver, so Selenium's Firefox driver cannot be used): navigate,
    evaluate a script, screenshot, and the console entries (``log.entryAdded``)."""

    def __init__(self, port: int) -> None:
        import base64  # noqa: F401 (used by screenshot)
        import json
        import subprocess

        try:
            import websocket  # websocket-client, a selenium dependency
        except ImportError:
            _missing("websocket-client is not installed (pip install -e '.[test]')")
        binary = shutil.which("firefox-esr") or shutil.which("firefox")
        if not binary:
            _missing("Debian's firefox-esr is not installed (apt-get install firefox-esr)")
        self._json = json
        self.proc = subprocess.Popen(
            [binary, "--headless", "--no-remote", "--profile", tempfile.mkdtemp(prefix="cpe-firefox-"),
             f"--remote-debugging-port={port}", "--window-size=1280,860"],
            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
        )
        end = time.monotonic() + 40
        while time.monotonic() < end:
            line = self.proc.stderr.readline()
            if "WebDriver BiDi listening" in line:
                break
            if not line and self.proc.poll() is not None:
                _missing(f"firefox-esr exited {self.proc.returncode} before its remote protocol listened")
        self.ws = websocket.create_connection(f"ws://127.0.0.1:{port}/session", timeout=30, suppress_origin=True)
        self._id = 0
        self.logs: list[dict] = []
        self.command("session.new", capabilities={})
        self.command("session.subscribe", events=["log.entryAdded"])
        self.context = self.command("browsingContext.getTree")["contexts"][0]["context"]

    def command(self, method: str, **params: Any) -> Any:
        self._id += 1
        self.ws.send(self._json.dumps({"id": self._id, "method": method, "params": params}))
        while True:
            msg = self._json.loads(self.ws.recv())
            if msg.get("method") == "log.entryAdded":
                self.logs.append(msg["params"])
            elif msg.get("id") == self._id:
                if msg.get("type") == "error":
                    raise AssertionError(f"firefox {method}: {msg.get('error')}: {msg.get('message')}")
                return msg["result"]

    def get(self, url: str) -> None:
        self.command("browsingContext.navigate", context=self.context, url=url, wait="complete")

    def evaluate(self, expression: str) -> Any:
        """The value of a JavaScript expression (JSON-serialisable results only)."""
        r = self.command("script.evaluate", target={"context": self.context}, awaitPromise=True,
                         expression=f"JSON.stringify({expression})")
        if r.get("type") == "exception":
            raise AssertionError(f"firefox script failed: {r['exceptionDetails'].get('text')}")
        return self._json.loads(r["result"]["value"])

    def screenshot(self, path: Path) -> None:
        import base64

        data = self.command("browsingContext.captureScreenshot", context=self.context)["data"]
        Path(path).write_bytes(base64.b64decode(data))

    def errors(self) -> list[str]:
        return [str(e.get("text")) for e in self.logs if e.get("level") == "error"]

    def quit(self) -> None:
        try:
            self.command("session.end")
        except Exception:  # noqa: BLE001 (closing: whatever the browser says, it is stopped below)
            pass
        self.ws.close()
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except Exception:  # noqa: BLE001
            self.proc.kill()
        self.proc.stderr.close()
