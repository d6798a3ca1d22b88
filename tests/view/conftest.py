"""Fixtures for the live view: `ferhal view` as a real subprocess, and headless Chromium through Selenium."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
CHROME_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
                "--window-size=1400,1200")


def read_url(proc: subprocess.Popen, prefix: str, timeout: float = 60.0) -> str:
    """The first ``http://`` URL on a line of ``proc``'s stdout that starts with ``prefix``."""
    import selectors

    assert proc.stdout is not None
    deadline = time.monotonic() + timeout
    seen = []
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while time.monotonic() < deadline:
            if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                break
            line = proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            if line.startswith(prefix) and "http://" in line:
                return line[line.index("http://"):].split()[0]
    proc.kill()
    raise AssertionError(f"no {prefix!r} URL within {timeout:g} s; output: {''.join(seen)[-2000:]}")


def stop(proc: subprocess.Popen, timeout: float = 30) -> int:
    """SIGTERM, wait, kill if it hangs; its exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
    return int(proc.returncode)


@pytest.fixture
def view() -> Iterator[Callable[..., tuple[subprocess.Popen, str]]]:
    """Start ``ferhal view --port 0 ARGS...``; returns (process, URL). Stopped at the end of the test."""
    procs: list[subprocess.Popen] = []

    def start(*args: str) -> tuple[subprocess.Popen, str]:
        proc = subprocess.Popen([sys.executable, "-m", "ferhal.cli", "view", "--port", "0", *args],
                                stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        procs.append(proc)
        return proc, read_url(proc, "ferhal view: serving", 30)

    yield start
    for p in procs:
        stop(p)


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    """Headless Chromium (Debian's chromium + chromium-driver, installed by .ci/run) with a fresh profile."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for flag in CHROME_FLAGS:
        opts.add_argument(flag)
    profile = tmp_path / "chromium-profile"
    profile.mkdir()
    opts.add_argument(f"--user-data-dir={profile}")
    env_home = {"HOME": str(tmp_path)}  # chromium writes its crash/cache folders under HOME
    os.environ.setdefault("HOME", env_home["HOME"])
    driver = webdriver.Chrome(options=opts, service=Service(CHROMEDRIVER))
    driver.set_page_load_timeout(30)
    try:
        yield driver
    finally:
        driver.quit()


def poll(fn: Callable[[], Any], timeout: float = 10.0, what: str = "condition", step: float = 0.05) -> Any:
    """Call ``fn`` until it returns something truthy (returned) or ``timeout`` s pass (AssertionError)."""
    deadline = time.monotonic() + timeout
    last: Any = None
    while time.monotonic() < deadline:
        try:
            last = fn()
        except Exception as exc:  # the page may be between two updates
            last = exc
        if last and not isinstance(last, Exception):
            return last
        time.sleep(step)
    raise AssertionError(f"{what}: not within {timeout:g} s (last: {last!r})")


@pytest.fixture(name="poll")
def poll_fixture() -> Callable[..., Any]:
    return poll
