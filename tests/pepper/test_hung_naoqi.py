"""The Pepper driver against a NAOqi service that stops answering or answers nonsense (issue 18 item 6).

The service is a tiny ALLeds hosted by libqi in its own process, so the driver's memory is measured alone.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from collections.abc import Iterator
from typing import Any

import pytest

import ferhal
from ferhal.drivers.pepper_leds.client import FAULT, MAX_PENDING, ONLINE
from ferhal.errors import DriverError
from ferhal.protocol.categories import Expression

DEADLINE = 10.0

SERVICE = r"""
import json, sys, threading
import qi
qi.logging.setLevel(qi.logging.ERROR)
mode, groups = sys.argv[1], json.loads(sys.argv[2])
listen = sys.argv[3] if len(sys.argv) > 3 else "tcp://127.0.0.1:0"

class ALLeds:
    def __init__(self):
        self.held = []  # promises of fades a hung robot never answers
        self.hung = mode == "hang"
        self.calls = 0
        self.lists = 0
        self.lock = threading.Lock()

    @qi.bind(qi.Dynamic, [])
    def listGroups(self):
        with self.lock:
            self.lists += 1
        if mode == "slow-list":
            threading.Event().wait(5.0)  # longer than the driver's timeout
        if mode == "late-list":  # answers after 1.5 s, without blocking the other methods meanwhile
            p = qi.Promise()
            threading.Timer(1.5, p.setValue, (groups,)).start()
            return p.future()
        return groups

    @qi.bind(qi.Void, [qi.String, qi.Int32, qi.Float], methodName="fadeRGB")
    def fadeRGB(self, name, rgb, duration):
        with self.lock:
            self.calls += 1
            self.last = rgb
            if mode == "refuse":
                raise RuntimeError("group " + name + " is busy")
            if not self.hung:
                return None
            p = qi.Promise()
            self.held.append(p)
            return p.future()

    @qi.bind(qi.Int32, [])
    def release(self):
        with self.lock:
            self.hung = False
            held, self.held = self.held, []
        for p in held:
            p.setValue(None)
        return len(held)

    @qi.bind(qi.Dynamic, [])
    def counts(self):
        with self.lock:
            return [self.calls, len(self.held), getattr(self, "last", -1), self.lists]

s = qi.Session()
s.listenStandalone(listen)
svc = ALLeds()
s.registerService("ALLeds", svc)
print([e for e in s.endpoints() if e.startswith("tcp://")][0], flush=True)
sys.stdin.read()  # until the test closes our stdin
s.close()
"""


def _wait(cond, what: str, timeout: float = DEADLINE) -> Any:
    end = time.monotonic() + timeout
    while True:
        v = cond()
        if v:
            return v
        if time.monotonic() > end:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.02)


@pytest.fixture
def service() -> Iterator[Any]:
    procs: list[subprocess.Popen] = []
    urls: list[str] = []

    def start(mode: str = "answer", groups: Any = ("FaceLeds", "ChestLeds"), listen: str = "") -> str:
        p = subprocess.Popen([sys.executable, "-c", SERVICE, mode, json.dumps(groups), *([listen] if listen else [])],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        procs.append(p)
        url = p.stdout.readline().strip()
        urls.append(url)
        assert url.startswith("tcp://"), url
        return url

    def stop(url: str) -> None:
        """End the service process listening on ``url`` (the robot goes away)."""
        p = next(p for p, u in zip(procs, urls, strict=True) if u == url and p.poll() is None)
        p.stdin.close()
        p.wait(timeout=10)

    start.stop = stop  # type: ignore[attr-defined]
    yield start
    for p in procs:
        if not p.stdin.closed:
            p.stdin.close()
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()


def _control(url: str, method: str) -> Any:
    import qi

    s = qi.Session()
    s.connect(url)
    try:
        return getattr(s.service("ALLeds"), method)()
    finally:
        s.close()


def _rss_kib() -> int:
    with open("/proc/self/status") as f:
        return int(next(ln for ln in f if ln.startswith("VmRSS:")).split()[1])


@pytest.mark.parametrize("groups", [{"FaceLeds": 1, "ChestLeds": 2}, ["FaceLeds", 7], "FaceLeds", None])
def test_list_groups_of_the_wrong_type_is_a_driver_error(service, groups):
    url = service(groups=groups)
    with pytest.raises(DriverError, match="listGroups .*expected a list of group names"):
        ferhal.open_driver("pepper", url=url, timeout=3.0)


def test_a_hung_service_bounds_the_calls_waiting_and_reports_a_fault(service):
    url = service("hang")
    d = ferhal.open_driver("pepper", url=url, timeout=1.0, backoff=(0.05, 0.4))
    try:
        assert d.status[0] == ONLINE
        colours = [Expression.HAPPY, Expression.SAD]
        before = _rss_kib()
        for i in range(20_000):  # every show changes the colour: two fadeRGB calls each
            d.show(colours[i % 2])
        grown = _rss_kib() - before
        # README "Memory bounds": calls waiting are bounded, so 20 k shows cost the driver next to nothing
        assert grown < 16 * 1024, f"{grown} KiB for 20 k shows"
        assert d.status[0] == FAULT and "not answering" in d.status[1]
        assert d.pending == MAX_PENDING
        assert d.stats["calls"] == MAX_PENDING and d.stats["calls_dropped"] == 40_000 - MAX_PENDING
        calls, held, _, _ = _control(url, "counts")
        assert calls == MAX_PENDING and held == MAX_PENDING
        # the robot answers again: back online, and the colour it should show is sent again
        assert _control(url, "release") == MAX_PENDING
        _wait(lambda: d.status[0] == ONLINE, "online again")
        _wait(lambda: d.pending == 0, "every call answered")
        _wait(lambda: _control(url, "counts")[0] > MAX_PENDING, "the colour sent again")
        assert _control(url, "counts")[2] == d.desired
    finally:
        d.close()


def test_answers_that_stop_without_a_flood_are_a_fault_too(service):
    url = service("hang")
    d = ferhal.open_driver("pepper", url=url, timeout=0.5, backoff=(0.05, 0.4))
    try:
        d.show(Expression.HAPPY)  # two calls, never answered
        _wait(lambda: d.status[0] == FAULT, "a fault once the calls wait longer than timeout + fade")
        assert d.pending == 2
        assert "not answering" in d.status[1] and "2 calls waiting" in d.status[1]
        _control(url, "release")
        _wait(lambda: d.status[0] == ONLINE, "online again")
    finally:
        d.close()


def test_a_list_groups_that_never_answers_fails_the_open_with_the_timeout(service):
    url = service("slow-list")
    start = time.monotonic()
    with pytest.raises(DriverError) as err:
        ferhal.open_driver("pepper", url=url, timeout=0.5)
    assert str(err.value) == f"ALLeds.listGroups at {url}: no answer from {url} within 0.5 s"
    assert time.monotonic() - start < 4.5  # bounded by the timeout, not by the service's 5 s


def test_refused_calls_are_counted_and_logged_and_sent_again(service, caplog):
    url = service("refuse")
    d = ferhal.open_driver("pepper", url=url, timeout=3.0, backoff=(0.05, 0.4))
    try:
        with caplog.at_level("WARNING", logger="ferhal.drivers.pepper_leds"):
            d.show(Expression.HAPPY)  # two fadeRGB calls (FaceLeds, ChestLeds), both refused by the robot
            _wait(lambda: d.stats["call_errors"] == 2, "both refusals counted")
            assert d.pending == 0  # an answer, even an error, is not a call waiting
            lines = [r.getMessage() for r in caplog.records if "failed" in r.getMessage()]
            assert len(lines) == 2, lines
            assert all(ln.startswith("ALLeds.fadeRGB(") and ln.endswith("is busy") for ln in lines), lines
            assert any("'FaceLeds'" in ln and "group FaceLeds is busy" in ln for ln in lines), lines
        # still connected: not a loss, so no reconnect; the planner forgot, so the same colour is sent again
        assert d.stats["disconnects"] == 0 and d.status[0] == ONLINE
        calls_before = _control(url, "counts")[0]
        assert calls_before == 2
        d.show(Expression.HAPPY)
        _wait(lambda: _control(url, "counts")[0] > calls_before, "the refused colour sent again")
    finally:
        d.close()


@pytest.mark.parametrize("close_while_connecting", [False, True])
def test_a_reconnect_that_succeeds_after_close_sends_nothing(service, close_while_connecting):
    url = service()
    d = ferhal.open_driver("pepper", url=url, timeout=3.0, backoff=(0.05, 0.2))
    try:
        d.show(Expression.HAPPY)
        _wait(lambda: _control(url, "counts")[0] == 2, "the two fades")
        service.stop(url)  # the robot goes away
        _wait(lambda: d.status[0] == FAULT, "the loss")
        service("late-list", listen=url)  # back on the same address, slow to list its groups
        _wait(lambda: _control(url, "counts")[3] >= 1, "the reconnect listing the groups")
        if close_while_connecting:
            d.close()  # while the reconnect waits for listGroups
            assert d.status == (0, "closed")
            time.sleep(2.0)  # listGroups has answered by now: the late link must not be used
            assert _control(url, "counts")[0] == 0  # no colour restored after close
        else:  # the positive control: the same reconnect, not closed, restores the colour
            _wait(lambda: d.status[0] == ONLINE, "online again")
            _wait(lambda: _control(url, "counts")[0] == 2, "the colour restored")
            assert _control(url, "counts")[2] == d.desired
    finally:
        d.close()
