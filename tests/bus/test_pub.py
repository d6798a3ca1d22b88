"""``ferhal pub``: one protocol v1 message onto a real broker, from a subprocess as a user runs it."""

from __future__ import annotations

import queue
import subprocess
import sys
from pathlib import Path

import pytest

import ferhal
from ferhal.protocol import Expression, ExpressionMessage, State, StatusMessage

FERHAL = str(Path(sys.executable).with_name("ferhal"))


def pub(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([FERHAL, "pub", *args], capture_output=True, text=True, timeout=60)


def test_pub_expression_reaches_a_subscriber(broker, closing) -> None:
    bus = closing(ferhal.connect(broker.url))
    got: queue.Queue = queue.Queue()
    bus.subscribe("ferhal/expressions/icub", lambda t, m, retained: got.put((t, m, retained)), with_retain=True)
    r = pub("expression", "--category", "happy", "--to", "icub", "--confidence", "0.875", "--broker", broker.url)
    assert r.returncode == 0, r.stderr
    assert r.stderr == ""
    topic, msg, retained = got.get(timeout=10)
    assert topic == "ferhal/expressions/icub" and retained is False
    assert isinstance(msg, ExpressionMessage)
    assert msg.category is Expression.HAPPY and msg.confidence == 0.875 and msg.source == "ferhal-pub"


def test_pub_status_is_retained_on_the_nodes_status_topic(broker, closing) -> None:
    r = pub("status", "--state", "fault", "--detail", "port lost", "--source", "icub-driver", "--broker", broker.url)
    assert r.returncode == 0, r.stderr
    bus = closing(ferhal.connect(broker.url))  # subscribes after: only a retained message can reach it
    got: queue.Queue = queue.Queue()
    bus.subscribe("ferhal/status/icub-driver", lambda t, m, retained: got.put((m, retained)), with_retain=True)
    msg, retained = got.get(timeout=10)
    assert retained is True
    assert isinstance(msg, StatusMessage)
    assert msg.state is State.FAULT and msg.detail == "port lost" and msg.source == "icub-driver"


def test_pub_topic_and_no_retain(broker, closing) -> None:
    bus = closing(ferhal.connect(broker.url))
    got: queue.Queue = queue.Queue()
    bus.subscribe("lab/test", lambda t, m: got.put(m))
    r = pub("status", "--state", "online", "--node", "probe", "--topic", "lab/test", "--no-retain", "--qos", "0",
            "--broker", broker.url)
    assert r.returncode == 0, r.stderr
    msg = got.get(timeout=10)
    assert msg.state is State.ONLINE and msg.source == "probe" and msg.detail is None
    later = closing(ferhal.connect(broker.url))
    stored: queue.Queue = queue.Queue()
    later.subscribe("lab/test", lambda t, m, retained: stored.put((m, retained)), with_retain=True)
    # The positive control: a retained message is sent on SUBSCRIBE, before what this connection publishes
    # after it, so the first message to arrive is the fence exactly when --no-retain kept nothing.
    fence = StatusMessage(state=State.OFFLINE, detail="fence", source="fence")
    assert later.publish("lab/test", fence, qos=1)
    first, retained = stored.get(timeout=10)
    assert (first.detail, retained) == ("fence", False), (first, retained)


@pytest.mark.parametrize(("args", "says"), [
    (["expression", "--category", "joy"], "'joy' is not one of"),
    (["expression", "--category", "happy", "--confidence", "1.5"], "key 11 (confidence)"),
    (["expression", "--category", "happy", "--to", "a/b"], "must be one non-empty topic level"),
    (["status", "--state", "online", "--source", "Bad Name"], "key 3 (source)"),
    (["status", "--state", "sleepy"], "'sleepy' is not one of"),
    (["status", "--state", "online", "--detail", "x" * 300], "key 31 (detail)"),
    (["status", "--state", "online", "--broker", "http://h:1"], "scheme 'http' is not supported"),
    (["status", "--state", "online", "--topic", "a/#"], "wildcard"),
    (["status", "--state", "online", "--qos", "3"], "--qos"),
    (["nonsense"], "invalid choice"),
])
def test_pub_bad_values_are_one_line_and_exit_2(free_port, args: list[str], says: str) -> None:
    r = pub(*args, *([] if "--broker" in args else ["--broker", f"mqtt://127.0.0.1:{free_port()}"]))
    assert r.returncode == 2, r
    assert says in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr
    assert r.stderr.startswith("ferhal pub")


def test_pub_without_a_broker_says_how_to_start_one(free_port) -> None:
    r = pub("expression", "--category", "sad", "--broker", f"mqtt://127.0.0.1:{free_port()}")
    assert r.returncode == 1
    assert r.stderr.startswith("ferhal pub: cannot reach broker mqtt://127.0.0.1:")
    assert "ferhal-broker" in r.stderr and "--broker" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
