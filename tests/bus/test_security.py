"""mqtts:// with a CA file and user:password@ against a mosquitto configured for them."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

import ferhal
from ferhal.bus import BusError


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


@pytest.fixture
def tls_files(tmp_path: Path) -> dict[str, Path]:
    """A throw-away CA and a server certificate for 127.0.0.1 signed by it (EC keys: fast)."""
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.crt", "-days", "2",
             "-subj", "/CN=ferhal test CA", cwd=tmp_path)
    _openssl("req", *ec, "-keyout", "server.key", "-out", "server.csr", "-subj", "/CN=127.0.0.1",
             cwd=tmp_path)
    (tmp_path / "san.ext").write_text("subjectAltName=IP:127.0.0.1\n")
    _openssl("x509", "-req", "-in", "server.csr", "-CA", "ca.crt", "-CAkey", "ca.key", "-CAcreateserial",
             "-out", "server.crt", "-days", "2", "-extfile", "san.ext", cwd=tmp_path)
    return {name: tmp_path / f"{name}" for name in ("ca.crt", "server.crt", "server.key")}


@pytest.fixture
def tls_broker(mosquitto_with, tls_files):
    conf = (
        f"cafile {tls_files['ca.crt']}\ncertfile {tls_files['server.crt']}\n"
        f"keyfile {tls_files['server.key']}\n"
    )
    return mosquitto_with(conf)


def test_mqtts_with_the_ca_in_the_url(tls_broker, tls_files) -> None:
    url = f"mqtts://127.0.0.1:{tls_broker.port}?ca={tls_files['ca.crt']}"
    with ferhal.connect(url) as a, ferhal.connect(f"mqtts://127.0.0.1:{tls_broker.port}",
                                                  ca_file=str(tls_files["ca.crt"])) as b:
        stream = a.messages("secure", timeout=10, raw=True)
        b.publish("secure", b"over tls", qos=1)
        assert next(stream) == ("secure", b"over tls")


def test_mqtts_without_our_ca_fails_verification(tls_broker) -> None:
    with pytest.raises(BusError, match="TLS handshake with broker mqtts://127.0.0.1:.* failed"):
        ferhal.connect(f"mqtts://127.0.0.1:{tls_broker.port}", timeout=5)


def test_missing_ca_file_is_a_config_error(tls_broker, tmp_path) -> None:
    with pytest.raises(ferhal.ConfigError, match="CA file .* does not exist"):
        ferhal.connect(f"mqtts://127.0.0.1:{tls_broker.port}", ca_file=str(tmp_path / "nope.pem"))


def test_plain_mqtt_to_a_tls_port_is_a_clear_error(tls_broker) -> None:
    with pytest.raises(BusError, match="broker mqtt://127.0.0.1:"):
        ferhal.connect(f"mqtt://127.0.0.1:{tls_broker.port}", timeout=2)


@pytest.fixture
def auth_broker(mosquitto_with, tmp_path: Path):
    pw = tmp_path / "passwords"
    subprocess.run(["mosquitto_passwd", "-b", "-c", str(pw), "robot", "p@ss:word"], check=True,
                   capture_output=True, timeout=30)
    return mosquitto_with(f"password_file {pw}\n", anonymous=False)


def test_user_and_password_from_the_url(auth_broker) -> None:
    url = f"mqtt://robot:p%40ss%3Aword@127.0.0.1:{auth_broker.port}"
    with ferhal.connect(url, node="authed") as bus:
        stream = bus.messages("mine", timeout=10, raw=True)
        bus.publish("mine", b"ok", qos=1)
        assert next(stream) == ("mine", b"ok")
        assert "p%40ss" not in repr(bus) and "word" not in repr(bus)


@pytest.mark.parametrize("userinfo", ["robot:wrong@", "", "stranger:p%40ss%3Aword@"])
def test_refused_credentials_are_a_clear_error(auth_broker, userinfo) -> None:
    with pytest.raises(BusError, match="refused the connection: Not authorized"):
        ferhal.connect(f"mqtt://{userinfo}127.0.0.1:{auth_broker.port}", timeout=5)
