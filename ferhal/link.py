"""ferhal-link: bridge a device link (serial or CAN) carrying protocol v1 to the bus, both ways.

From the device: status messages go to ``ferhal/status/<name>`` (retained), anything else to
``--up-topic``. To the device: every message on ``--topic`` (default
``ferhal/expressions/<name>``). The core (:class:`LinkBridge`) takes a publish callable and is
tested without a broker; :class:`LinkRunner` owns the device, reopening it with backoff when it
goes away; :func:`main` is the command line.
"""

from __future__ import annotations

import argparse
import logging
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any, Protocol

from ferhal.clihelp import finish
from ferhal.errors import ConfigError, DriverError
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

PROG = "ferhal-link"
log = logging.getLogger("ferhal.link")

Publish = Callable[[str, Message, bool], Any]  # (topic, message, retain)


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
    """Routes messages between one device and the bus; knows nothing of serial ports or MQTT."""

    def __init__(self, name: str, publish: Publish, *, up_topic: str | None = None) -> None:
        self.name = name
        self.publish = publish
        self.status_topic = f"ferhal/status/{name}"
        self.up_topic = up_topic or f"ferhal/devices/{name}"
        self.device: DeviceLink | None = None
        self.counts: Counter[str] = Counter()
        self._lock = threading.Lock()
        self._seq = 0
        self._last_face: ExpressionMessage | None = None
        self._restore_pending = False

    def from_device(self, msg: Message) -> None:
        """A message the device sent: status to its retained topic, the rest to the up topic."""
        if isinstance(msg, StatusMessage):
            if self._restore_pending:  # the device's first word since it (re)appeared
                self._restore_pending = False
                self._restore()
            self.publish(self.status_topic, msg, True)
            self.counts["status_up"] += 1
        else:
            self.publish(self.up_topic, msg, False)
            self.counts["up"] += 1

    def deliver(self, msg: Message) -> bool:
        """Send a bus message to the device; False (and counted) when the device is not there."""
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
                log.warning("sending to %s failed: %s", device.where, exc)
                return False
        self.counts["down"] += 1
        return True

    def attach(self, device: DeviceLink | None) -> None:
        """Set (or clear) the open device that deliver() writes to. A device that (re)appears is sent
        the last expression delivered, so a board that was unplugged or reset shows the face again:
        at once, and again with its first status (a board that was still booting lost the first)."""
        with self._lock:
            self.device = device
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
        self._seq = (self._seq + 1) % (1 << 32)
        detail = f"link lost: {reason}".encode()[:256].decode("utf-8", "ignore")
        msg = StatusMessage(state=State.OFFLINE, detail=detail, source=self.name, seq=self._seq, stamp=now_us())
        self.publish(self.status_topic, msg, True)


# ------------------------------------------------------------------ device links


class SerialDevice:
    """A serial port (any pyserial URL) with protocol v1 stream framing."""

    def __init__(self, url: str, baud: int = 115200, max_message_size: int = DEFAULT_MAX_MESSAGE) -> None:
        import serial

        try:
            self.port = serial.serial_for_url(url, baudrate=baud, timeout=0.1, write_timeout=2.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DriverError(f"cannot open serial port {url!r}: {exc}") from exc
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
            self.port.timeout = timeout  # pyserial reconfigures the tty here: a vanished port fails already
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
        except (FerhalError, OSError) as exc:
            raise DriverError(f"cannot open CAN {kw['interface']}:{kw['channel']}: {exc}") from exc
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
    """Keeps a device open (reopening with exponential backoff) and pumps its messages to the bridge."""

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
        self.opens = 0
        self.dropped = 0  # bad frames over every connection so far

    def run(self) -> None:
        """Until stop is set: open, pump, and on loss report, wait and reopen."""
        delay = self.backoff_min
        lost_reported = False
        while not self.stop.is_set():
            try:
                device = self.open_device()
            except FerhalError as exc:
                if not lost_reported:
                    log.warning("device %s unavailable: %s (retrying)", self.bridge.name, exc)
                    self.bridge.device_lost(str(exc))
                    self._report(State.FAULT, f"device unavailable: {exc}", force=True)
                    lost_reported = True
                self.stop.wait(delay)
                delay = min(delay * 2, self.backoff_max)
                continue
            self.opens += 1
            log.info("device %s connected on %s", self.bridge.name, device.where)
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
        """Tell on_state (the link's own bus status) what is going on, with the bad-frame count."""
        if self.on_state is None:
            return
        total = self.dropped + (device.dropped if device is not None else 0)
        now = (int(state), f"{what}; bad frames {total}"[:256])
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
    from ferhal.bus.cli import add_common_arguments

    p = argparse.ArgumentParser(prog=PROG, description="Bridge a protocol-v1 device (serial or CAN) to the bus.")
    add_common_arguments(p)
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--serial", metavar="URL", help="serial port or pyserial URL (/dev/ttyUSB0, socket://h:p)")
    where.add_argument("--can-channel", metavar="CH", help="CAN channel (e.g. can0, or a virtual channel name)")
    p.add_argument("--baud", type=int, default=115200, help="serial baud rate (default 115200)")
    p.add_argument("--can-interface", default="socketcan", help="python-can interface (default socketcan)")
    p.add_argument("--rx-id", type=_int, default=0x7E8, help="CAN ID the device sends on (default 0x7E8)")
    p.add_argument("--tx-id", type=_int, default=0x7E0, help="CAN ID the device listens on (default 0x7E0)")
    p.add_argument("--extended-id", action="store_true", help="29-bit CAN IDs")
    p.add_argument("--fd", action="store_true", help="CAN FD frames (64 bytes)")
    p.add_argument("--name", required=True, help="the device's name: ferhal/status/<name>, ferhal/expressions/<name>")
    p.add_argument("--topic", help="topic whose messages go to the device (default ferhal/expressions/<name>)")
    p.add_argument("--up-topic", help="topic for the device's non-status messages (default ferhal/devices/<name>)")
    p.add_argument("--max-message", type=int, default=DEFAULT_MAX_MESSAGE, help="serial receive limit in bytes")
    p.add_argument("--backoff-max", type=float, default=10.0, help="longest wait between reopen attempts (s)")
    return finish(p)


def main(argv: list[str] | None = None) -> int:
    """Run the bridge until SIGINT/SIGTERM; 1 with a one-line reason when it cannot start."""
    from ferhal.bus import BusError, check_node, check_pattern, check_topic, connect
    from ferhal.bus.cli import fail, setup_logging, stop_on_signals

    args = build_parser().parse_args(argv)
    setup_logging(args)
    try:
        name = check_node(args.name)
        topic = check_pattern(args.topic or f"ferhal/expressions/{name}")
        up_topic = check_topic(args.up_topic or f"ferhal/devices/{name}")
        node = check_node(f"{name}-link"[:32])
        if args.max_message < 1:
            raise ConfigError(f"--max-message {args.max_message}: must be at least 1")
        if not args.serial:  # the IDs are configuration: refused now, not retried in the reopen loop
            from ferhal.protocol.can import CanConfig

            CanConfig(rx_id=args.rx_id, tx_id=args.tx_id, extended_id=args.extended_id, fd=args.fd)
    except FerhalError as exc:
        return fail(PROG, exc)

    def open_device() -> DeviceLink:
        if args.serial:
            return SerialDevice(args.serial, args.baud, args.max_message)
        return CanDevice(interface=args.can_interface, channel=args.can_channel, rx_id=args.rx_id,
                         tx_id=args.tx_id, extended_id=args.extended_id, fd=args.fd)

    try:
        bus = connect(args.broker, node=node)
    except (BusError, ConfigError) as exc:
        return fail(PROG, exc)
    with bus, stop_on_signals() as stop:
        bridge = LinkBridge(name, lambda t, m, retain: bus.publish(t, m, qos=1 if retain else 0, retain=retain),
                            up_topic=up_topic)
        runner = LinkRunner(bridge, open_device, stop, backoff_max=args.backoff_max, on_state=bus.set_status)

        def to_device(_topic: str, msg: Message) -> None:
            bridge.deliver(msg)

        bus.subscribe(topic, to_device)
        log.info("%s: %s <-> %s / %s", PROG, args.serial or args.can_channel, topic, bridge.status_topic)
        runner.run()
        bridge.device_lost("ferhal-link stopped")
        log.info("stopped: %s; bad frames %d", dict(bridge.counts), runner.dropped)
    # closing the bus waits for its own offline status (QoS 1), so the device's goes out before it
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
