"""A two-node RabbitMQ cluster with the MQTT plugin, one node per namespace host (a helper for the tests).

Each node runs ``/usr/lib/rabbitmq/bin/rabbitmq-server`` directly as root (the ``/usr/sbin``
wrappers switch user and cookie) with everything under its own temporary folder: database, logs,
configuration, enabled plugins, and ``$HOME/.erlang.cookie``. Node names resolve through
``/etc/netns/<ns>/hosts`` (``ip netns exec`` mounts it over /etc/hosts there; the global file is
never edited), and epmd, the Erlang distribution and the MQTT listener bind the host's address
only. Nodes are started one after the other (both at once stalled waiting for a leader: issue 13).
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

from netns import Lab, kill_ns_processes

SERVER = Path("/usr/lib/rabbitmq/bin/rabbitmq-server")
CTL = Path("/usr/lib/rabbitmq/bin/rabbitmqctl")
MQTT_PORT = 1883
#: one cookie for the whole cluster (Erlang nodes only talk to nodes with the same cookie)
COOKIE = "FERHALTESTCLUSTERCOOKIE"
#: seconds a node may take to accept MQTT (measured 11-17 s on this kind of machine; generous for CI load)
START_TIMEOUT = 90.0


def missing() -> str | None:
    """None when RabbitMQ's server and its MQTT plugin are installed, else what to install (one line)."""
    if not SERVER.exists() or not CTL.exists():
        return f"{SERVER} is not installed: apt-get install rabbitmq-server (.ci/run does it)"
    if not list(Path("/usr/lib/rabbitmq/lib").glob("rabbitmq_server-*/plugins/rabbitmq_mqtt-*")):
        return "RabbitMQ's MQTT plugin (rabbitmq_mqtt) is not installed with rabbitmq-server"
    return None


def mqtt_accepts(addr: str, port: int = MQTT_PORT, timeout: float = 2.0) -> bool:
    """True if ``addr:port`` answers an MQTT 3.1.1 CONNECT with a CONNACK that accepts (return code 0)."""
    connect = bytes([0x10, 18, 0, 4]) + b"MQTT" + bytes([4, 0x02, 0, 10, 0, 6]) + b"fhprob"
    try:
        with socket.create_connection((addr, port), timeout=timeout) as s:
            s.sendall(connect)
            s.settimeout(timeout)
            ack = b""
            while len(ack) < 4:
                chunk = s.recv(4 - len(ack))
                if not chunk:
                    return False
                ack += chunk
            s.sendall(bytes([0xE0, 0]))  # DISCONNECT
    except OSError:
        return False
    return ack[0] == 0x20 and ack[3] == 0


@dataclass
class RabbitNode:
    """One RabbitMQ node on ``host`` (a host of ``lab``), its files under ``folder``."""

    lab: Lab
    host: str
    folder: Path
    peers: list[str]  # every node name of the cluster, this one included
    proc: subprocess.Popen[bytes] | None = None
    started_in: float | None = None  # seconds from start to the first accepted MQTT CONNECT

    @property
    def addr(self) -> str:
        return self.lab.hosts[self.host]

    @property
    def name(self) -> str:
        return f"rabbit@{self.host}"

    @property
    def url(self) -> str:
        return f"mqtt://{self.addr}:{MQTT_PORT}"

    def env(self) -> dict[str, str]:
        """The environment of this node's server and of rabbitmqctl talking to it."""
        f = self.folder
        ip = ",".join(self.addr.split("."))
        return {
            "PATH": os.environ.get("PATH", "/usr/bin:/bin"),
            "LANG": "C.UTF-8",
            "HOME": str(f / "home"),
            "RABBITMQ_NODENAME": self.name,
            "RABBITMQ_NODE_IP_ADDRESS": self.addr,
            "RABBITMQ_CONF_ENV_FILE": str(f / "rabbitmq-env.conf"),
            "RABBITMQ_CONFIG_FILE": str(f / "rabbitmq.conf"),
            "RABBITMQ_ADVANCED_CONFIG_FILE": str(f / "advanced.config"),
            "RABBITMQ_ENABLED_PLUGINS_FILE": str(f / "enabled_plugins"),
            "RABBITMQ_MNESIA_BASE": str(f / "mnesia"),
            "RABBITMQ_LOG_BASE": str(f / "log"),
            "RABBITMQ_PID_FILE": str(f / "rabbit.pid"),
            "ERL_EPMD_ADDRESS": self.addr,
            "RABBITMQ_SERVER_ADDITIONAL_ERL_ARGS": f"-kernel inet_dist_use_interface {{{ip}}}",
            "RABBITMQ_CTL_ERL_ARGS": f"-kernel inet_dist_use_interface {{{ip}}}",
        }

    def prepare(self) -> None:
        """Write the node's folder: configuration, plugins, cookie, and the namespace's hosts file."""
        f = self.folder
        for sub in ("home", "mnesia", "log"):
            (f / sub).mkdir(parents=True, exist_ok=True)
        cookie = f / "home" / ".erlang.cookie"
        cookie.write_text(COOKIE)
        cookie.chmod(0o400)
        (f / "rabbitmq-env.conf").write_text("")
        (f / "enabled_plugins").write_text("[rabbitmq_mqtt].\n")
        conf = [
            f"listeners.tcp.default = {self.addr}:5672",
            f"mqtt.listeners.tcp.default = {self.addr}:{MQTT_PORT}",
            "mqtt.allow_anonymous = true",
            "loopback_users = none",  # the anonymous MQTT user (guest) comes from other hosts
            "cluster_formation.peer_discovery_backend = classic_config",
            *(f"cluster_formation.classic_config.nodes.{i} = {n}" for i, n in enumerate(self.peers, 1)),
        ]
        (f / "rabbitmq.conf").write_text("\n".join(conf) + "\n")
        hosts_dir = Path("/etc/netns") / self.lab.ns(self.host)
        hosts_dir.mkdir(parents=True, exist_ok=True)
        lines = ["127.0.0.1 localhost", *(f"{a} {h}" for h, a in self.lab.hosts.items())]
        (hosts_dir / "hosts").write_text("\n".join(lines) + "\n")

    def start(self) -> None:
        """Start the server in the background, its output to ``folder/server.log`` (never a pipe)."""
        self.prepare()
        with open(self.folder / "server.log", "ab") as log:
            self.proc = subprocess.Popen(self.lab.cmd(self.host, [str(SERVER)]), stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, env=self.env(), start_new_session=True)
        self._t0 = time.monotonic()

    def wait_mqtt(self, seen_from: str, timeout: float = START_TIMEOUT) -> float:
        """Wait until the node accepts an MQTT CONNECT (probed from host ``seen_from``); seconds since start."""
        probe = f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import rabbitmq; " \
                f"sys.exit(0 if rabbitmq.mqtt_accepts({self.addr!r}) else 1)"
        deadline = self._t0 + timeout
        while time.monotonic() < deadline:
            if self.proc is not None and self.proc.poll() is not None:
                raise RuntimeError(f"RabbitMQ node {self.name} exited ({self.proc.returncode}):\n{self.tail()}")
            r = subprocess.run(self.lab.cmd(seen_from, [sys.executable, "-c", probe]), capture_output=True, timeout=20)
            if r.returncode == 0:
                self.started_in = time.monotonic() - self._t0
                return self.started_in
            time.sleep(0.3)
        raise RuntimeError(f"RabbitMQ node {self.name} did not accept MQTT within {timeout:g} s:\n{self.tail()}")

    def ctl(self, *args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
        """``rabbitmqctl -n NODE ARGS`` inside the node's namespace, with its HOME (cookie)."""
        return subprocess.run(self.lab.cmd(self.host, [str(CTL), "-n", self.name, *args]), capture_output=True,
                              text=True, timeout=timeout, env=self.env(), stdin=subprocess.DEVNULL)

    def running_nodes(self) -> list[str]:
        """The cluster's running nodes as this node sees them (``rabbitmqctl cluster_status``)."""
        import json

        r = self.ctl("cluster_status", "--formatter", "json")
        if r.returncode != 0:
            return []
        try:
            return sorted(json.loads(r.stdout).get("running_nodes", []))
        except ValueError:
            return []

    def tail(self, n: int = 3000) -> str:
        out = []
        for p in [self.folder / "server.log", *sorted((self.folder / "log").glob("*.log"))]:
            if p.exists():
                out.append(f"--- {p.name}\n" + p.read_text(errors="replace")[-n:])
        return "\n".join(out)

    def stop(self) -> None:
        """SIGTERM, then SIGKILL the process group (the server script, beam), then whatever is left in the
        host's namespace (epmd daemonizes into its own session; only this node runs there)."""
        if self.proc is None:
            return
        for sig, wait in ((signal.SIGTERM, 20), (signal.SIGKILL, 10)):
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(timeout=wait)
            except subprocess.TimeoutExpired:
                continue
            if sig == signal.SIGTERM:  # the script is gone; beam and epmd of the group may linger
                try:
                    os.killpg(self.proc.pid, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            break
        kill_ns_processes(self.lab.ns(self.host))
        self.proc = None

    def remove_hosts(self) -> None:
        shutil.rmtree(Path("/etc/netns") / self.lab.ns(self.host), ignore_errors=True)


@dataclass
class Cluster:
    """Two (or more) RabbitMQ nodes on the given hosts of ``lab``, clustered by classic config."""

    lab: Lab
    hosts: list[str]
    folder: Path
    nodes: list[RabbitNode] = field(default_factory=list)

    def __post_init__(self) -> None:
        names = [f"rabbit@{h}" for h in self.hosts]
        self.nodes = [RabbitNode(self.lab, h, self.folder / h, names) for h in self.hosts]

    def start(self, seen_from: str, timeout: float = START_TIMEOUT) -> None:
        """Start the nodes one after the other, each accepting MQTT before the next; then check the cluster."""
        for node in self.nodes:
            node.start()
            node.wait_mqtt(seen_from, timeout)
        want = sorted(n.name for n in self.nodes)
        deadline = time.monotonic() + timeout
        while True:
            seen = {n.name: n.running_nodes() for n in self.nodes}
            if all(v == want for v in seen.values()):
                return
            if time.monotonic() > deadline:
                raise RuntimeError(f"the RabbitMQ cluster did not form within {timeout:g} s: running nodes {seen}, "
                                   f"want {want}\n" + "\n".join(n.tail() for n in self.nodes))
            time.sleep(1)

    def stop(self) -> None:
        for node in reversed(self.nodes):
            node.stop()
        for node in self.nodes:
            node.remove_hosts()


def probe(a: str, b: str, wait: float = 1.5) -> dict[str, object]:
    """What differs from ferhal-broker, measured with MQTT clients on nodes ``a`` and ``b`` (addresses).

    Run inside a namespace host (``python rabbitmq.py A B`` prints it as JSON). Each "nothing
    arrived" answer has a positive control in the same dictionary (the exact-topic retained on ``a``,
    the live message across nodes).
    """
    import paho.mqtt.client as mqtt

    clients: list[mqtt.Client] = []

    def client(host: str) -> tuple[mqtt.Client, list[tuple[str, bytes, bool, int]]]:
        c = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"fhprobe{len(clients)}",
                        protocol=mqtt.MQTTv311)
        got: list[tuple[str, bytes, bool, int]] = []
        c.on_message = lambda _c, _u, m: got.append((m.topic, m.payload, bool(m.retain), m.qos))
        c.connect(host, MQTT_PORT, keepalive=10)
        c.loop_start()
        clients.append(c)
        return c, got

    def received(host: str, filters: list[tuple[str, int]], until: int = 1) -> list[tuple[str, bytes, bool, int]]:
        c, got = client(host)
        c.subscribe(filters)
        deadline = time.monotonic() + wait
        while len(got) < until and time.monotonic() < deadline:
            time.sleep(0.02)
        return got

    try:
        pub, _ = client(a)
        pub.publish("fhprobe/ret/one", b"r", qos=1, retain=True).wait_for_publish(10)
        out: dict[str, object] = {
            "retained_exact_same_node": bool(received(a, [("fhprobe/ret/one", 1)])),
            "retained_wildcard_same_node": bool(received(a, [("fhprobe/ret/+", 1)])),
            "retained_exact_other_node": bool(received(b, [("fhprobe/ret/one", 1)])),
        }
        live, got = client(b)
        live.subscribe([("fhprobe/live/#", 2)])
        time.sleep(0.5)  # the subscription reaches the other node
        pub.publish("fhprobe/live/q2", b"2", qos=2).wait_for_publish(10)
        pub.publish("fhprobe/live/a.b", b".", qos=1).wait_for_publish(10)
        pub.publish("fhprobe/live/a*b", b"*", qos=1).wait_for_publish(10)
        deadline = time.monotonic() + 5
        while len(got) < 3 and time.monotonic() < deadline:
            time.sleep(0.02)
        by_payload = {p: (t, q) for t, p, _r, q in got}
        out["live_across_nodes"] = b"2" in by_payload
        out["qos2_delivered_as"] = by_payload.get(b"2", ("", None))[1]
        out["topic_with_dot_arrives_as"] = by_payload.get(b".", (None,))[0]
        out["topic_with_star_arrives_as"] = by_payload.get(b"*", (None,))[0]
        out["sys_topics"] = bool(received(a, [("$SYS/#", 0)]))
        pub.publish("fhprobe/ret/one", b"", qos=1, retain=True).wait_for_publish(10)  # leave nothing retained
        return out
    finally:
        for c in clients:
            c.disconnect()
            c.loop_stop()


if __name__ == "__main__":
    import json

    print(json.dumps(probe(sys.argv[1], sys.argv[2])))
