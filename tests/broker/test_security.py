"""Config file, users (password file + passwd command), ACLs, TLS and $SYS, with paho as the client."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from broker_helpers import DEADLINE, Raw, broker_command, uid

from ferhal.broker import codec
from ferhal.broker.auth import load_password_file, parse_password_file, set_password
from ferhal.errors import ConfigError


def _passwd(path: Path, user: str, password: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        broker_command() + ["passwd", str(path), user],
        input=password + "\n",
        text=True,
        capture_output=True,
        timeout=60,
    )


def test_passwd_command_writes_salted_hashes(tmp_path: Path) -> None:
    f = tmp_path / "users"
    assert _passwd(f, "alice", "s3cret").returncode == 0
    assert _passwd(f, "bob", "s3cret").returncode == 0
    assert _passwd(f, "alice", "changed").returncode == 0  # replaces, does not duplicate
    lines = f.read_text().splitlines()
    assert [ln.split(":")[0] for ln in lines] == ["bob", "alice"]
    assert all(ln.split(":")[1] == "scrypt" for ln in lines)
    assert "s3cret" not in f.read_text() and lines[0].split(":")[5] != lines[1].split(":")[5]  # salts differ
    assert f.stat().st_mode & 0o077 == 0
    users = load_password_file(f)
    assert users["alice"].verify(b"changed") and not users["alice"].verify(b"s3cret")
    bad = _passwd(f, "ev:il", "x")
    assert bad.returncode != 0 and "user name" in bad.stderr


def test_password_file_errors_name_the_line() -> None:
    with pytest.raises(ConfigError, match="line 2"):
        parse_password_file("# comment\nalice:md5:xx\n")


@pytest.fixture
def secured(ferhal_factory, tmp_path: Path):
    users = tmp_path / "users.txt"
    set_password(users, "alice", "wonderland")
    set_password(users, "bob", "builder")
    cfg = f"""
[auth]
users_file = "{users.name}"

[sys]
interval = 0.2

[acl.users.alice]
publish = ["lab/#", "home/%u/#"]
subscribe = ["lab/#", "$SYS/#"]

[acl.default]
publish = ["lab/public"]
subscribe = ["lab/public"]
"""
    return ferhal_factory(cfg)


def test_connack_codes_for_credentials(secured, paho_factory) -> None:
    assert paho_factory(secured.port).connect(expect=None)[0] == 5  # anonymous: not authorized
    assert paho_factory(secured.port, username="alice", password="wrong").connect(expect=None)[0] == 4
    assert paho_factory(secured.port, username="nobody", password="x").connect(expect=None)[0] == 4
    assert paho_factory(secured.port, username="alice", password="wonderland").connect()[0] == 0


def test_acl_subscribe_denied_gets_0x80_and_publish_denied_is_dropped(secured, paho_factory) -> None:
    alice = paho_factory(secured.port, username="alice", password="wonderland")
    alice.connect()
    assert alice.subscribe(("lab/#", 1), ("secret/#", 1), ("home/alice/x", 1)) == [1, 0x80, 0x80]
    bob = paho_factory(secured.port, username="bob", password="builder")
    bob.connect()
    assert bob.subscribe(("lab/public", 1), ("lab/#", 1)) == [1, 0x80]
    bob.publish("lab/private", b"denied", qos=1)  # acknowledged but silently dropped
    bob.publish("lab/public", b"allowed", qos=1)
    alice.publish("home/alice/x", b"own", qos=1)  # %u expands to the user name
    got = alice.expect(1)
    assert [m.payload for m in got] == [b"allowed"]
    assert bob.expect(1)[0].payload == b"allowed"
    stats = paho_factory(secured.port, username="alice", password="wonderland")
    stats.connect()
    stats.subscribe(("$SYS/broker/publish/denied", 0))
    while int(stats.expect(1)[0].payload) < 1:
        pass


def test_sys_topics_are_retained_and_count(ferhal_factory, paho_factory) -> None:
    b = ferhal_factory("[sys]\ninterval = 0.2\n")
    c = paho_factory(b.port)
    c.connect()
    t = uid("sys")
    c.subscribe((t, 0))
    for _ in range(3):
        c.publish(t, b"x" * 10, qos=0)
    c.expect(3)
    watcher = paho_factory(b.port)
    watcher.connect()
    watcher.subscribe(("$SYS/broker/#", 0))
    seen: dict[str, bytes] = {}

    def enough() -> bool:
        return (
            int(seen.get("$SYS/broker/messages/received", b"0")) >= 3
            and int(seen.get("$SYS/broker/messages/sent", b"0")) >= 3
            and int(seen.get("$SYS/broker/clients/connected", b"0")) >= 2
        )

    while not enough():
        m = watcher.expect(1)[0]
        seen[m.topic] = m.payload
    for key in ("bytes/received", "bytes/sent", "messages/dropped", "version", "uptime"):
        assert f"$SYS/broker/{key}" in seen


def _make_cert(tmp: Path) -> tuple[Path, Path]:
    cert, key = tmp / "cert.pem", tmp / "key.pem"
    if shutil.which("openssl"):
        subprocess.run(
            [
                "openssl",
                "req",
                "-x509",
                "-newkey",
                "rsa:2048",
                "-nodes",
                "-keyout",
                str(key),
                "-out",
                str(cert),
                "-days",
                "2",
                "-subj",
                "/CN=localhost",
                "-addext",
                "subjectAltName=IP:127.0.0.1,DNS:localhost",
            ],
            check=True,
            capture_output=True,
            timeout=60,
        )
        return cert, key
    crypto = pytest.importorskip("cryptography")
    del crypto
    import datetime
    import ipaddress

    from cryptography import x509
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import NameOID

    k = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "localhost")])
    now = datetime.datetime.now(datetime.UTC)
    c = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(k.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - datetime.timedelta(hours=1))
        .not_valid_after(now + datetime.timedelta(days=2))
        .add_extension(x509.SubjectAlternativeName([x509.IPAddress(ipaddress.ip_address("127.0.0.1"))]), critical=False)
        .sign(k, hashes.SHA256())
    )
    cert.write_bytes(c.public_bytes(serialization.Encoding.PEM))
    key.write_bytes(
        k.private_bytes(serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption())
    )
    return cert, key


def test_tls_listener(ferhal_factory, paho_factory, tmp_path: Path) -> None:
    cert, key = _make_cert(tmp_path)
    b = ferhal_factory(f'[tls]\nport = @TLS_PORT@\ncertfile = "{cert}"\nkeyfile = "{key}"\n', tls=True)
    assert b.tls_port
    c = paho_factory(b.tls_port, tls_ca=str(cert))
    c.connect()
    t = uid("tls")
    c.subscribe((t, 1))
    c.publish(t, b"secret", qos=1)
    assert c.expect(1)[0].payload == b"secret"
    # a plain client on the TLS port gets nowhere, and the plain port still works
    plain = Raw(b.tls_port)
    plain.send_packet(codec.Connect(client_id="plain"))
    assert plain.closed_by_broker()
    paho_factory(b.port).connect()


@pytest.mark.parametrize(
    ("text", "rule"),
    [
        ("prot = 1\n", "prot is not a known setting"),
        ("[limits]\nmax_connections = 0\n", "at least 1"),
        ("port = 'x'\n", "wrong type"),
        ("[tls]\ncertfile = 'a.pem'\n", "together"),
        ("[acl.users.a]\npublish = 'x'\n", "list"),
        ("port = [", "not valid TOML"),
        ("host = ''\n", "host: '' is empty"),  # asyncio would listen on every interface
    ],
)
def test_bad_config_exits_with_one_line(tmp_path: Path, text: str, rule: str) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    r = subprocess.run(
        broker_command() + ["--config", str(cfg), "--port", "0"],
        capture_output=True,
        text=True,
        timeout=DEADLINE,
    )
    assert r.returncode == 2
    assert rule in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_port_in_use_exits_2_after_retrying(ferhal_factory) -> None:
    b = ferhal_factory()
    r = subprocess.run(broker_command() + ["--port", str(b.port)], capture_output=True, text=True, timeout=DEADLINE)
    assert r.returncode == 2 and "cannot listen" in r.stderr  # a config error (DECISIONS), after 5 s of retries


def test_sigterm_stops_cleanly(ferhal_factory) -> None:
    b = ferhal_factory()
    b.proc.terminate()
    assert b.proc.wait(DEADLINE) == 0


def test_module_entry_point_runs() -> None:
    r = subprocess.run(
        [sys.executable, "-m", "ferhal.broker.cli", "--help"],
        capture_output=True,
        text=True,
        timeout=DEADLINE,
    )
    assert r.returncode == 0 and "--config" in r.stdout


def test_passwd_into_a_missing_folder_is_one_line(tmp_path: Path) -> None:
    r = _passwd(tmp_path / "no-such-dir" / "users", "alice", "s3cret")
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "no-such-dir" in r.stderr


def test_passwd_file_is_private_even_over_a_stale_tmp_file(tmp_path: Path) -> None:
    f = tmp_path / "users"
    stale = tmp_path / "users.tmp"  # left behind by an interrupted earlier run, world-readable
    stale.write_text("junk\n")
    stale.chmod(0o644)
    set_password(f, "alice", "s3cret")
    assert f.stat().st_mode & 0o077 == 0
    assert load_password_file(f)["alice"].verify(b"s3cret")
