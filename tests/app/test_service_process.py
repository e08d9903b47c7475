"""`polyprune run` as a process, as systemd runs it: sd_notify (READY, WATCHDOG, STOPPING),
SIGTERM stops it safely, the last will after a kill -9, and a kill in the middle of a prune
session: after the restart no finished cut is repeated and none is lost."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
from collections import Counter
from pathlib import Path

from edge.app.journal import Journal
from tests.app.conftest import ROOT_DIR, Broker, Probe, config_toml, local


def start(tmp_path: Path, broker: Broker, at: str, env: dict[str, str] | None = None
          ) -> subprocess.Popen[bytes]:
    """The service on a stopped simulated clock at `at`, logging to tmp_path/service.log."""
    config = tmp_path / "config.toml"
    if not config.exists():
        config.write_text(config_toml(tmp_path / "data", broker.port))
    log = (tmp_path / "service.log").open("ab")
    return subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "-v", "run", "--config", str(config),
         "--sim-start", at, "--sim-rate", "0"],
        cwd=ROOT_DIR, stdout=log, stderr=log, env={**os.environ, **(env or {})})


def online(probe: Probe, after: int = 0) -> None:
    probe.wait_for_sync("/availability", lambda m: m.payload == b"online", after=after,
                        timeout_s=60)


def test_sigterm_stops_safely_and_notifies_systemd(tmp_path: Path, broker: Broker,
                                                   probe: Probe) -> None:
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify.sock"))
    notify.settimeout(30)
    proc = start(tmp_path, broker, local(31, 12).isoformat(),
                 {"NOTIFY_SOCKET": str(tmp_path / "notify.sock")})
    try:
        messages = [notify.recv(4096).decode() for _ in range(3)]
        assert messages[0] == "READY=1"
        online(probe)
        while "WATCHDOG=1" not in messages:
            messages.append(notify.recv(4096).decode())
        mark = probe.mark()
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    while "STOPPING=1" not in messages:
        messages.append(notify.recv(4096).decode())
    notify.close()
    stopping = probe.wait_for_sync("/state", lambda m: m.json()["state"] == "stopping",
                                   after=mark)
    offline = probe.wait_for_sync("/availability", lambda m: m.payload == b"offline",
                                  after=mark)
    assert probe.messages.index(stopping) < probe.messages.index(offline)
    wal = tmp_path / "data" / "journal.sqlite-wal"
    assert not wal.exists() or wal.stat().st_size == 0  # checkpointed and closed
    log = (tmp_path / "service.log").read_text()
    assert "stopping: making everything safe" in log


def test_last_will_after_kill_9(tmp_path: Path, broker: Broker, probe: Probe) -> None:
    proc = start(tmp_path, broker, local(31, 12).isoformat())
    try:
        online(probe)
        mark = probe.mark()
        proc.kill()
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    will = probe.wait_for_sync("/availability", lambda m: m.payload == b"offline", after=mark,
                               timeout_s=20)
    assert will.payload == b"offline"
    late = Probe(broker.port)  # a client connecting now gets the retained "offline"
    late.start()
    try:
        retained = late.wait_for_sync("/availability")
        assert retained.retain and retained.payload == b"offline"
    finally:
        late.stop()


def test_kill_during_a_prune_session_then_restart(tmp_path: Path, broker: Broker,
                                                  probe: Probe) -> None:
    at = local(35, 19, 30).isoformat()  # estimation (19:00) and pruning are due: both run
    proc = start(tmp_path, broker, at)
    try:
        probe.wait_for_sync("/event", lambda m: m.json()["type"] == "pruned", timeout_s=60)
        proc.kill()  # the power cut: in the middle of the session
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    with Journal(tmp_path / "data" / "journal.sqlite") as journal:
        before = {r.plant: r.status for r in journal.actions(1, 35, "prune")}
    # the day-35 plan of this garden (3 cuts with the calibrated set): one done at the kill
    assert len(before) >= 3 and "done" in before.values()
    assert set(before.values()) != {"done"}, "the session finished before the kill"
    mark = probe.mark()
    proc = start(tmp_path, broker, at)
    try:
        session = probe.wait_for_sync("/event", lambda m: m.json()["type"] == "prune session",
                                      after=mark, timeout_s=60)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    with Journal(tmp_path / "data" / "journal.sqlite") as journal:
        after = {r.plant: r.status for r in journal.actions(1, 35, "prune")}
        prunes = journal.rows("prunes", 1, 35)
        task = journal.task_status(1, "prune@35")
    assert after == dict.fromkeys(before, "done")  # none lost
    assert sorted(session.json()["skipped"]) == sorted(p for p, s in before.items()
                                                       if s == "done")  # none repeated
    pruned = Counter(m.json()["plant"] for m in probe.on("/event")
                     if m.json()["type"] == "pruned")
    assert pruned == Counter(dict.fromkeys(before, 1))  # each plant cut exactly once
    assert sorted(p["plant"] for p in prunes if p["outcome"] == "done") == sorted(before)
    assert task == "done"
