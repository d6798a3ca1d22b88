"""ferhal-link: bridge a device link (serial or CAN) carrying protocol v1 to the bus, both ways.

From the device: status messages go to ``ferhal/status/<name>`` (retained, re-sequenced and in
the link's name, the device's own fields in the detail), anything else to ``--up-topic``. To the
device: every message on ``--topic`` (default ``ferhal/expressions/<name>``), through a bounded
drop-oldest queue and a writer thread, so a device that stops reading never stalls the bus. The
core (:class:`LinkBridge`) takes a publish callable and is tested without a broker;
:class:`LinkRunner` owns the device, reopening it with backoff when it goes away; :func:`main` is
the command line.
"""

from __future__ import annotations

import argparse
import logging
import re
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, Protocol

from ferhal.bus.queues import MessageStream
from ferhal.bus.status import StatusClock, clip
from ferhal.clihelp import finish
from ferhal.errors import ConfigError, DriverError, MissingExtraError
from ferhal.protocol import (
    DEFAULT_MAX_MESSAGE,
    Deframer,
    ExpressionMessage,
    Message,
    State,
    StatusMessage,
    frame,
    now_us,
)
from ferhal.protocol.errors import FerhalError
from ferhal.serial_hints import serial_hint

PROG = "ferhal-link"
log = logging.getLogger("ferhal.link")

Publish = Callable[[str, Message | bytes, bool], Any]  # (topic, message, retain)
#: messages waiting for the device; beyond this the oldest are dropped (and counted)
QUEUE_SIZE = 100


class DeviceLink(Protocol):
    """One open connection to a device: messages out, messages in, bad input counted."""

    where: str

    def send(self, msg: Message) -> None: ...

    def recv(self, timeout: float) -> list[Message]: ...

    @property
    def dropped(self) -> int: ...

    def close(self) -> None: ...


# ------------------------------------------------------------------ the pure-ish core


class LinkBridge:
    """Routes messages between one device and the bus; knows nothing of serial ports or MQTT.

    Statuses from the device are relayed in the link's name (``source``) with the link's own
    ``seq`` (:class:`ferhal.bus.status.StatusClock`), so a device that restarts its counter, or a
    restarted link, never makes the topic's ``seq`` go back; the device's source, seq and stamp go
    into the detail.
    """

    def __init__(self, name: str, publish: Publish, *, up_topic: str | None = None, source: str | None = None,
                 queue_size: int = QUEUE_SIZE) -> None:
        self.name = name
        self.source = source or f"{name}-link"[:32]
        self.publish = publish
        self.status_topic = f"ferhal/status/{name}"
        self.up_topic = up_topic or f"ferhal/devices/{name}"
        self.device: DeviceLink | None = None
        self.counts: Counter[str] = Counter()
        self.clock = StatusClock()
        self.queue = MessageStream(queue_size)
        self.ever_connected = False
        self._lock = threading.Lock()
        #: held from a status's seq to its publication: the heartbeat can never land a stale status last
        self._status_lock = threading.Lock()
        self._last_status: tuple[int, str] | None = None
        self._last_sent = 0.0
        self._last_face: ExpressionMessage | None = None
        self._restore_pending = False

    def from_device(self, msg: Message) -> None:
        """A message the device sent: status to its retained topic (relayed), the rest to the up topic."""
        if isinstance(msg, StatusMessage):
            if self._restore_pending:  # the device's first word since it (re)appeared
                self._restore_pending = False
                self._restore()
            fields = f" (from {msg.source or '-'} seq {msg.seq} stamp {msg.stamp})"
            detail = clip(msg.detail or "", 256 - len(fields.encode())) + fields
            self._publish_status(int(msg.state), detail)
            self.counts["status_up"] += 1
        else:
            self.publish(self.up_topic, msg, False)
            self.counts["up"] += 1

    def _publish_status(self, state: int, detail: str) -> None:
        with self._status_lock:
            self._publish_status_locked(state, detail)

    def _publish_status_locked(self, state: int, detail: str) -> None:
        msg = StatusMessage(state=State(state), detail=detail or None, source=self.source, seq=self.clock.next(),
                            stamp=now_us())
        self._last_status, self._last_sent = (state, detail), time.monotonic()
        self.publish(self.status_topic, msg, True)

    def observe(self, msg: Message) -> None:
        """A status seen on the device's topic (maybe from an earlier link): continue after its seq."""
        if isinstance(msg, StatusMessage):
            self.clock.observe(msg.seq)

    def heartbeat(self, period: float) -> None:
        """Re-publish the device's last status when nothing was relayed for ``period`` s (a lost device
        cannot send its own heartbeat)."""
        with self._status_lock:  # the last status read and re-sent as one step (no newer one in between)
            if self._last_status is not None and time.monotonic() - self._last_sent >= period:
                self._publish_status_locked(*self._last_status)

    def enqueue(self, msg: Message) -> None:
        """Queue a bus message for the device without ever blocking (the oldest is dropped when full)."""
        self.queue.put(("", msg))

    @property
    def queue_dropped(self) -> int:
        """Messages for the device dropped because it did not take them fast enough."""
        return self.queue.dropped

    def write_loop(self, stop: threading.Event) -> None:
        """The writer thread: deliver queued messages to the device until ``stop`` is set."""
        while not stop.is_set():
            item = self.queue.get(timeout=0.2)
            if item is not None:
                self.deliver(item[1])

    def deliver(self, msg: Message) -> bool:
        """Send a bus message to the device now; False (and counted) when the device is not there."""
        with self._lock:
            if isinstance(msg, ExpressionMessage):
                self._last_face = msg  # what the device should show, also after it comes back
            device = self.device
            if device is None:
                self.counts["down_dropped"] += 1
                log.debug("device %s is not connected: dropped a %s", self.name, type(msg).__name__)
                return False
            try:
                device.send(msg)
            except (OSError, FerhalError) as exc:
                self.counts["down_failed"] += 1
                n = self.counts["down_failed"]
                if n <= 10 or n % 1000 == 0:
                    log.warning("sending to %s failed: %s [%d so far]", device.where, exc, n)
                return False
        self.counts["down"] += 1
        return True

    def attach(self, device: DeviceLink | None) -> None:
        """Set (or clear) the open device that deliver() writes to. A device that (re)appears is sent
        the last expression delivered, so a board that was unplugged or reset shows the face again:
        at once, and again with its first status (a board that was still booting lost the first)."""
        with self._lock:
            self.device = device
            if device is not None:
                self.ever_connected = True
            self._restore_pending = device is not None
        self._restore()

    def _restore(self) -> None:
        with self._lock:
            device, face = self.device, self._last_face
            if device is None or face is None:
                return
            try:
                device.send(face)
                self.counts["restored"] += 1
            except (OSError, FerhalError) as exc:
                self.counts["down_failed"] += 1
                log.warning("restoring the face on %s failed: %s", device.where, exc)

    def device_lost(self, reason: str) -> None:
        """Publish the device's offline status on its behalf (it cannot say so itself)."""
        self._publish_status(State.OFFLINE, clip(f"link lost: {reason}"))

    def goodbye(self) -> None:
        """At a clean stop: the device is offline; a device that never connected leaves no status at all."""
        if self.ever_connected:
            self.device_lost(f"{PROG} stopped")
        else:
            self.publish(self.status_topic, b"", True)  # clears the retained "unavailable" status


# ------------------------------------------------------------------ device links


class SerialDevice:
    """A serial port (any pyserial URL) with protocol v1 stream framing."""

    def __init__(self, url: str, baud: int = 115200, max_message_size: int = DEFAULT_MAX_MESSAGE) -> None:
        import serial

        try:
            self.port = serial.serial_for_url(url, baudrate=baud, timeout=0.1, write_timeout=2.0)
        except ValueError as exc:  # pyserial's word for a URL or setting it cannot take: permanent
            raise ConfigError(f"serial port {url!r}: {exc}") from exc
        except (serial.SerialException, OSError) as exc:
            reason = re.sub(r"\[Errno \d+\] ", "", str(exc))
            raise DriverError(f"cannot open serial port {url!r}: {reason}; {serial_hint(url, exc, 'led-board')}") \
                from exc
        self.where = url
        self.deframer = Deframer(max_message_size=max_message_size)
        self._serial = serial
        self._wlock = threading.Lock()

    def send(self, msg: Message) -> None:
        data = frame(msg)
        with self._wlock:
            try:
                self.port.write(data)
            except (self._serial.SerialException, OSError) as exc:
                raise DriverError(f"write to {self.where} failed: {exc}") from exc

    def recv(self, timeout: float) -> list[Message]:
        try:
            if self.port.timeout != timeout:  # pyserial reconfigures the tty here (a vanished port fails already)
                self.port.timeout = timeout
            chunk = self.port.read(max(1, self.port.in_waiting))
        except (self._serial.SerialException, OSError, TypeError) as exc:
            raise DriverError(f"read from {self.where} failed: {exc}") from exc
        before = self.deframer.dropped
        msgs = self.deframer.feed(chunk)
        if self.deframer.dropped != before:
            log.warning("%s: dropped %d bad frame(s) (%s); %d so far", self.where, self.deframer.dropped - before,
                        self.deframer.last_error, self.deframer.dropped)
        return msgs

    @property
    def dropped(self) -> int:
        return self.deframer.dropped

    def close(self) -> None:
        try:
            self.port.close()
        except Exception as exc:  # closing a port that vanished
            log.debug("closing %s: %s", self.where, exc)


class CanDevice:
    """A device on CAN / CAN FD: one message per ISO-TP transfer (ferhal.protocol.can)."""

    def __init__(self, **kw: Any) -> None:
        from ferhal.protocol.can import CanConfig, CanLink

        cfg = CanConfig(rx_id=kw["rx_id"], tx_id=kw["tx_id"], extended_id=kw.get("extended_id", False),
                        fd=kw.get("fd", False), max_message_size=kw.get("max_message_size"))
        try:
            self.link = CanLink(cfg, interface=kw["interface"], channel=kw["channel"])
        except ImportError as exc:
            raise MissingExtraError(str(exc)) from exc
        except (FerhalError, OSError) as exc:
            raise DriverError(f"cannot open CAN {kw['interface']}:{kw['channel']}: {exc} "
                              "(is the interface up? ip link set <channel> up)") from exc
        self.where = f"{kw['interface']}:{kw['channel']} rx=0x{cfg.rx_id:X} tx=0x{cfg.tx_id:X}"

    def send(self, msg: Message) -> None:
        self.link.send(msg)

    def recv(self, timeout: float) -> list[Message]:
        before = self.link.dropped
        msg = self.link.recv(timeout=timeout)
        if self.link.dropped != before:
            log.warning("%s: dropped %d bad payload(s); %d so far", self.where, self.link.dropped - before,
                        self.link.dropped)
        return [] if msg is None else [msg]

    @property
    def dropped(self) -> int:
        return self.link.dropped

    def close(self) -> None:
        self.link.close()


# ------------------------------------------------------------------ the loop around a device


class LinkRunner:
    """Keeps a device open (reopening with exponential backoff) and pumps its messages to the bridge.

    ``wait=False`` makes a device that cannot be opened the first time an error (:meth:`run` raises
    its DriverError); once it was open, a lost device is always reopened. A ConfigError (a setting
    the device can never take) is raised at once, never retried.
    """

    def __init__(
        self,
        bridge: LinkBridge,
        open_device: Callable[[], DeviceLink],
        stop: threading.Event,
        *,
        backoff_min: float = 0.2,
        backoff_max: float = 10.0,
        poll: float = 0.2,
        on_state: Callable[[int, str], Any] | None = None,
        report_every: float = 1.0,
        wait: bool = True,
    ) -> None:
        self.bridge = bridge
        self.on_state = on_state
        self.report_every = report_every
        self._reported: tuple[int, str] | None = None
        self._reported_at = 0.0
        self.open_device = open_device
        self.stop = stop
        self.backoff_min = backoff_min
        self.backoff_max = backoff_max
        self.poll = poll
        self.wait = wait
        self.opens = 0
        self.dropped = 0  # bad frames over every connection so far

    def run(self) -> None:
        """Until stop is set: open, pump, and on loss report, wait and reopen."""
        delay = self.backoff_min
        lost_reported = False
        while not self.stop.is_set():
            try:
                device = self.open_device()
            except ConfigError:
                raise
            except FerhalError as exc:
                if not self.wait and self.opens == 0:
                    raise
                if not lost_reported:
                    what = "waiting for the device (--wait)" if self.opens == 0 else "device unavailable"
                    log.warning("%s %s: %s; retrying, at most %g s apart", what, self.bridge.name, exc,
                                self.backoff_max)
                    self.bridge.device_lost(str(exc))
                    self._report(State.FAULT, f"{what}: {exc}", force=True)
                    lost_reported = True
                self.stop.wait(delay)
                delay = min(delay * 2, self.backoff_max)
                continue
            self.opens += 1
            lost_reported = False
            log.info("device %s connected on %s: %s <-> %s", self.bridge.name, device.where,
                     self.bridge.status_topic, self.bridge.up_topic)
            self.bridge.attach(device)
            self._report(State.ONLINE, f"connected to {device.where}", force=True)
            reason = self._pump(device)
            self.bridge.attach(None)
            self.dropped += device.dropped
            device.close()
            if reason is None:
                break  # stopped
            log.warning("device %s lost on %s: %s", self.bridge.name, device.where, reason)
            self.bridge.device_lost(reason)
            self._report(State.FAULT, f"device lost: {reason}", force=True)
            lost_reported = True
            delay = self.backoff_min
            self.stop.wait(delay)

    def _report(self, state: int, what: str, *, force: bool = False, device: DeviceLink | None = None) -> None:
        """Tell on_state (the link's own bus status) what is going on, with the bad-frame and drop counts."""
        if self.on_state is None:
            return
        total = self.dropped + (device.dropped if device is not None else 0)
        counts = self.bridge.counts
        dropped = self.bridge.queue_dropped + counts["down_failed"] + counts["down_dropped"]
        tail = f"; bad frames {total}; dropped {dropped} for the device"
        now = (int(state), clip(what, 256 - len(tail.encode())) + tail)
        if now == self._reported or (not force and time.monotonic() - self._reported_at < self.report_every):
            return
        self._reported, self._reported_at = now, time.monotonic()
        try:
            self.on_state(*now)
        except FerhalError as exc:
            log.error("cannot report link state %r: %s", now, exc)

    def _pump(self, device: DeviceLink) -> str | None:
        while not self.stop.is_set():
            try:
                msgs = device.recv(self.poll)
            except FerhalError as exc:
                return str(exc)
            self._report(State.ONLINE, f"connected to {device.where}", device=device)
            for msg in msgs:
                try:
                    self.bridge.from_device(msg)
                except FerhalError as exc:
                    log.error("cannot publish a %s from the device: %s", type(msg).__name__, exc)
        return None


# ------------------------------------------------------------------ command line


def _int(text: str) -> int:
    return int(text, 0)


def build_parser() -> argparse.ArgumentParser:
    from ferhal.bus.cli import add_common_arguments, add_heartbeat_argument, add_wait_argument, positive_int

    p = argparse.ArgumentParser(prog=PROG, description="Bridge a protocol-v1 device (serial or CAN) to the bus.")
    add_common_arguments(p)
    add_wait_argument(p, "the broker and the device")
    add_heartbeat_argument(p)
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--serial", metavar="URL", help="serial port or pyserial URL (/dev/ttyUSB0, socket://h:p)")
    where.add_argument("--can-channel", metavar="CH", help="CAN channel (e.g. can0, or a virtual channel name)")
    p.add_argument("--baud", type=int, default=115200, help="serial baud rate (default 115200)")
    p.add_argument("--can-interface", default="socketcan", help="python-can interface (default socketcan)")
    p.add_argument("--rx-id", type=_int, default=0x7E8, help="CAN ID the device sends on (default 0x7E8)")
    p.add_argument("--tx-id", type=_int, default=0x7E0, help="CAN ID the device listens on (default 0x7E0)")
    p.add_argument("--extended-id", action="store_true", help="29-bit CAN IDs (default 11-bit)")
    p.add_argument("--fd", action="store_true", help="CAN FD frames of 64 bytes (default classic CAN)")
    p.add_argument("--name", required=True, help="the device's name: ferhal/status/<name>, ferhal/expressions/<name>")
    p.add_argument("--topic", help="topic whose messages go to the device (default ferhal/expressions/<name>)")
    p.add_argument("--up-topic", help="topic for the device's non-status messages (default ferhal/devices/<name>)")
    p.add_argument("--max-message", type=positive_int, default=DEFAULT_MAX_MESSAGE,
                   help=f"serial receive limit in bytes (default {DEFAULT_MAX_MESSAGE})")
    p.add_argument("--queue", type=positive_int, default=QUEUE_SIZE,
                   help=f"messages waiting for a slow device; the oldest are dropped beyond (default {QUEUE_SIZE})")
    p.add_argument("--backoff-max", type=float, default=10.0,
                   help="longest wait between reopen attempts in seconds (default 10)")
    return finish(p)


def _check_can(args: argparse.Namespace) -> None:
    """The CAN settings that can never work, refused before anything starts (ConfigError)."""
    from ferhal.protocol.can import CanConfig

    try:
        import can
        import isotp  # noqa: F401
    except ImportError as exc:
        raise MissingExtraError(f"--can-channel needs the CAN extra ({exc.name or 'python-can, can-isotp'} is "
                                "missing): pip install 'ferhal[can]'") from None
    if args.can_interface not in can.VALID_INTERFACES:
        known = ", ".join(sorted(can.VALID_INTERFACES))
        raise ConfigError(f"unknown CAN interface {args.can_interface!r}: python-can knows {known}")
    CanConfig(rx_id=args.rx_id, tx_id=args.tx_id, extended_id=args.extended_id, fd=args.fd)


def main(argv: list[str] | None = None) -> int:
    """Run the bridge until SIGINT/SIGTERM; 2 for a configuration error, 1 when it cannot start."""
    from ferhal.bus import BusError, check_node, check_pattern, check_topic
    from ferhal.bus.cli import broker_error, connect_bus, fail, setup_logging, stop_on_signals

    args = build_parser().parse_args(argv)
    setup_logging(args)
    try:
        name = check_node(args.name)
        topic = check_pattern(args.topic or f"ferhal/expressions/{name}")
        up_topic = check_topic(args.up_topic or f"ferhal/devices/{name}")
        node = check_node(f"{name}-link"[:32])
        if args.baud < 1:
            raise ConfigError(f"--baud {args.baud}: a baud rate must be a positive number of bits per second")
        if not 0 < args.backoff_max < float("inf"):
            raise ConfigError(f"--backoff-max {args.backoff_max}: must be a finite number of seconds > 0")
        if not args.serial:  # configuration: refused now, not retried in the reopen loop
            _check_can(args)
    except FerhalError as exc:
        return fail(PROG, exc, 2)

    def open_device() -> DeviceLink:
        if args.serial:
            return SerialDevice(args.serial, args.baud, args.max_message)
        return CanDevice(interface=args.can_interface, channel=args.can_channel, rx_id=args.rx_id,
                         tx_id=args.tx_id, extended_id=args.extended_id, fd=args.fd)

    with stop_on_signals() as stop:
        try:
            bus = connect_bus(args.broker, node, wait=args.wait, stop=stop, log=log, heartbeat=args.heartbeat)
        except ConfigError as exc:
            return fail(PROG, exc, 2)
        except BusError as exc:
            return fail(PROG, broker_error(exc))
        if bus is None:
            return 0  # stopped while waiting for the broker
        with bus:
            bridge = LinkBridge(name, lambda t, m, retain: bus.publish(t, m, qos=1 if retain else 0, retain=retain),
                                up_topic=up_topic, source=node, queue_size=args.queue)
            runner = LinkRunner(bridge, open_device, stop, backoff_max=args.backoff_max, on_state=bus.set_status,
                                wait=args.wait)
            bus.subscribe(bridge.status_topic, lambda _t, m: bridge.observe(m))  # seq goes on from what is there
            bus.subscribe(topic, lambda _t, m: bridge.enqueue(m))  # never blocks the network thread
            writer_stop = threading.Event()
            threads = [threading.Thread(target=bridge.write_loop, args=(writer_stop,), name="link writer",
                                        daemon=True)]
            if args.heartbeat:
                threads.append(threading.Thread(target=_beat, args=(bridge, args.heartbeat, writer_stop),
                                                name="link heartbeat", daemon=True))
            for t in threads:
                t.start()
            log.debug("%s: %s <-> %s / %s", PROG, args.serial or args.can_channel, topic, bridge.status_topic)
            try:
                runner.run()
            except ConfigError as exc:
                return fail(PROG, exc, 2)
            except FerhalError as exc:  # no device at start, without --wait
                return fail(PROG, f"{exc}; or pass --wait to wait for it", 1)
            finally:
                writer_stop.set()
                bridge.queue.close()
                for t in threads:
                    t.join(timeout=5)
                bridge.goodbye()
            counts = dict(bridge.counts, queue_dropped=bridge.queue_dropped)
            log.info("stopped: %s; bad frames %d", counts, runner.dropped)
    # closing the bus flushes the device's status (QoS 1) before its own goodbye
    return 0


def _beat(bridge: LinkBridge, period: float, stop: threading.Event) -> None:
    """Re-publish the device's last status when it has been quiet for a heartbeat period."""
    while not stop.wait(min(period, 1.0)):
        try:
            bridge.heartbeat(period)
        except FerhalError as exc:
            log.debug("heartbeat for %s: %s", bridge.name, exc)


if __name__ == "__main__":
    import sys

    sys.exit(main())
