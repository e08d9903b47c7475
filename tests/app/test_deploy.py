"""deploy/: the systemd unit passes `systemd-analyze verify` with no output at all, its
hardening score, the mosquitto ACL (only the operator may send commands) and the install
script's syntax."""

from __future__ import annotations

import contextlib
import getpass
import re
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import paho.mqtt.client as mqtt
import pytest
from paho.mqtt.enums import CallbackAPIVersion

from tests.app.conftest import MOSQUITTO, free_port

ROOT = Path(__file__).resolve().parents[2]
DEPLOY = ROOT / "deploy"
SYSTEMD_ANALYZE = shutil.which("systemd-analyze")
INSTALLED = "/opt/polyprune/venv/bin/polyprune"


def unit_for_this_machine(tmp_path: Path) -> Path:
    """The unit with the installed binary's path pointed at this checkout's venv (verify
    checks that ExecStart= exists); nothing else changed."""
    text = (DEPLOY / "polyprune.service").read_text()
    assert INSTALLED in text
    binary = ROOT / ".venv" / "bin" / "polyprune"
    if not binary.exists():
        pytest.skip(f"no {binary} to stand for {INSTALLED}")
    path = tmp_path / "polyprune.service"
    path.write_text(text.replace(INSTALLED, str(binary)))
    return path


def test_unit_settings() -> None:
    text = (DEPLOY / "polyprune.service").read_text()
    for line in ("Type=notify", "Restart=on-failure", "RestartPreventExitStatus=2",
                 "ProtectSystem=strict",
                 "SupplementaryGroups=dialout gpio spi", "DeviceAllow=char-spi rw",
                 "User=polyprune", "KillSignal=SIGTERM",
                 "StateDirectory=polyprune"):
        assert re.search(rf"^{re.escape(line)}$", text, re.M), line
    assert re.search(r"^WatchdogSec=\d+$", text, re.M)


@pytest.mark.skipif(SYSTEMD_ANALYZE is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_verify_is_silent(tmp_path: Path) -> None:
    unit = unit_for_this_machine(tmp_path)
    proc = subprocess.run([SYSTEMD_ANALYZE, "verify", str(unit)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout == "" and proc.stderr == "", proc.stderr


@pytest.mark.skipif(SYSTEMD_ANALYZE is None, reason="systemd-analyze is not installed")
def test_systemd_analyze_security_score(tmp_path: Path) -> None:
    unit = unit_for_this_machine(tmp_path)
    proc = subprocess.run([SYSTEMD_ANALYZE, "security", "--offline=yes", str(unit)],
                          capture_output=True, text=True, timeout=60)
    found = re.search(r"Overall exposure level for \S+: ([0-9.]+) (\w+)", proc.stdout)
    assert found, proc.stdout[-500:]
    print(f"systemd-analyze security: {found.group(1)} {found.group(2)}")
    assert float(found.group(1)) <= 2.5  # "OK" or better: the hardening is in place


def test_install_script_parses() -> None:
    proc = subprocess.run(["sh", "-n", str(DEPLOY / "install.sh")], capture_output=True,
                          text=True, timeout=30)
    assert proc.returncode == 0, proc.stderr


class Client:
    """A paho client as one MQTT account, recording what it receives."""

    def __init__(self, port: int, user: str | None, password: str | None) -> None:
        self.received: list[str] = []
        self.refused: int | None = None
        self.ready = threading.Event()
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2,
                                  client_id=f"{user}-{time.time_ns()}")
        if user is not None:
            self.client.username_pw_set(user, password)
        self.client.on_connect = self._on_connect
        self.client.on_message = lambda c, u, m: self.received.append(m.topic)
        self.client.connect("127.0.0.1", port)
        self.client.loop_start()

    def _on_connect(self, client: mqtt.Client, userdata: object, flags: object, reason: object,
                    properties: object) -> None:
        if getattr(reason, "is_failure", False):
            self.refused = int(reason.value)  # type: ignore[attr-defined]
        self.ready.set()

    def stop(self) -> None:
        self.client.disconnect()
        self.client.loop_stop()


@pytest.mark.skipif(shutil.which("mosquitto_passwd") is None, reason="no mosquitto_passwd")
def test_mosquitto_acl_lets_only_the_operator_command(tmp_path: Path) -> None:
    # the accounts as install.sh makes them: plain text hashed in place, no password in argv
    passwd = tmp_path / "passwd"
    passwd.write_text("".join(f"{user}:{user}-pw\n" for user in
                              ("polyprune", "operator", "viewer")))
    subprocess.run(["mosquitto_passwd", "-U", str(passwd)], check=True, capture_output=True,
                   timeout=30)
    assert "operator-pw" not in passwd.read_text()
    port = free_port()
    conf = tmp_path / "mosquitto.conf"
    shipped = (DEPLOY / "mosquitto" / "polyprune.conf").read_text()
    conf.write_text(f"user {getpass.getuser()}\n"  # stay who we are (files are in tmp_path)
                    + shipped.replace("listener 1883 127.0.0.1", f"listener {port} 127.0.0.1")
                    .replace("/etc/mosquitto/polyprune.passwd", str(passwd))
                    .replace("/etc/mosquitto/polyprune.acl",
                             str(DEPLOY / "mosquitto" / "polyprune.acl")))
    broker = subprocess.Popen([MOSQUITTO, "-c", str(conf)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL)
    clients: list[Client] = []
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            with contextlib.suppress(OSError), socket.create_connection(("127.0.0.1", port), 0.2):
                break
            time.sleep(0.02)
        service = Client(port, "polyprune", "polyprune-pw")
        operator = Client(port, "operator", "operator-pw")
        viewer = Client(port, "viewer", "viewer-pw")
        anonymous = Client(port, None, None)
        clients = [service, operator, viewer, anonymous]
        for c in clients:
            assert c.ready.wait(5)
        assert anonymous.refused is not None  # no anonymous access
        service.client.subscribe("polyprune/+/cmd/+", qos=1)
        operator.client.subscribe("polyprune/#", qos=1)
        time.sleep(0.2)
        viewer.client.publish("polyprune/bed1/cmd/prune", b"", qos=1).wait_for_publish(5)
        service.client.publish("polyprune/bed1/cmd/estop", b"", qos=1).wait_for_publish(5)
        operator.client.publish("polyprune/bed1/cmd/pause", b"", qos=1).wait_for_publish(5)
        service.client.publish("polyprune/bed1/state", b"{}", qos=1).wait_for_publish(5)
        service.client.publish("polyprune/bed1/image/overhead", b"\xff\xd8", qos=1
                               ).wait_for_publish(5)
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and ("polyprune/bed1/state" not in operator.received
                                               or not service.received):
            time.sleep(0.02)
        time.sleep(0.2)
        assert service.received == ["polyprune/bed1/cmd/pause"]
        assert "polyprune/bed1/state" in operator.received
        assert "polyprune/bed1/image/overhead" in operator.received  # the image entity
        assert "polyprune/bed1/cmd/prune" not in operator.received
        assert "polyprune/bed1/cmd/estop" not in operator.received
        # a 100 kB command never reaches the service: the broker drops the client that sent it
        operator.client.publish("polyprune/bed1/cmd/irrigate", b"{" + b" " * 100_000 + b"}",
                                qos=0)
        time.sleep(0.5)
        assert service.received == ["polyprune/bed1/cmd/pause"]
    finally:
        for c in clients:
            c.stop()
        broker.terminate()
        broker.wait(10)


@pytest.mark.skipif(SYSTEMD_ANALYZE is None, reason="systemd-analyze is not installed")
def test_the_farm_ingest_unit_verifies_and_is_hardened(tmp_path: Path) -> None:
    text = (DEPLOY / "farm" / "polyprune-farm-ingest.service").read_text()
    binary = ROOT / ".venv" / "bin" / "polyprune"
    if not binary.exists():
        pytest.skip(f"no {binary} to stand for {INSTALLED}")
    unit = tmp_path / "polyprune-farm-ingest.service"
    unit.write_text(text.replace(INSTALLED, str(binary)))
    proc = subprocess.run([SYSTEMD_ANALYZE, "verify", str(unit)], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0 and proc.stdout == "" and proc.stderr == "", proc.stderr
    proc = subprocess.run([SYSTEMD_ANALYZE, "security", "--offline=yes", str(unit)],
                          capture_output=True, text=True, timeout=60)
    found = re.search(r"Overall exposure level for \S+: ([0-9.]+) (\w+)", proc.stdout)
    assert found and float(found.group(1)) <= 2.5, proc.stdout[-500:]
