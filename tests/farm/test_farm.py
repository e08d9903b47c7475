"""A farm of two beds: two twin gardens on one Pi's mosquitto, bridged by the shipped
bridge block (TLS, one account per bed) to the shipped central broker; two ingesters
write a real PostgreSQL. The farm's network goes down while the gardens work (a relay
standing for it drops the bridges' connections), comes back, then the central broker
itself restarts, and the store holds every row exactly once."""

from __future__ import annotations

import asyncio
import json
import ssl
import time
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
import psycopg
import pytest
from paho.mqtt.enums import CallbackAPIVersion

from edge.app.config import parse_config
from edge.app.journal import Journal
from edge.app.service import build_app
from edge.farm.ingest import Ingester, IngestOptions
from edge.farm.store import MIGRATIONS, Message, migrate, rows_of, schema_version, write
from tests.app.conftest import GARDEN, Broker, SimClock, config_toml, free_port, local
from tests.farm.conftest import CentralBroker, NetworkLink, bridge_block

BEDS = ("bed-a", "bed-b")
PASSWORDS = {"bed-a": "pw-a", "bed-b": "pw-b", "farm-ingest": "pw-ingest",
             "farm-operator": "pw-operator"}


async def until(test: Any, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not test():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        await asyncio.sleep(0.05)


def client(central: CentralBroker, user: str, client_id: str) -> mqtt.Client:
    made = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=client_id,
                       protocol=mqtt.MQTTv311)
    made.username_pw_set(user, PASSWORDS[user])
    made.tls_set(ca_certs=str(central.ca), tls_version=ssl.PROTOCOL_TLS_CLIENT)
    return made


def counts(dsn: str, bed: str) -> dict[str, int]:
    with psycopg.connect(dsn) as conn:
        return {table: conn.execute(f"SELECT count(*) FROM {table} WHERE bed = %s",
                                    (bed,)).fetchone()[0]
                for table in ("events", "states", "prunes", "doses")}


@pytest.fixture
async def farm(tmp_path: Path) -> Any:
    """(central broker, the Pi's broker, the network between them)."""
    central = CentralBroker(tmp_path / "central", PASSWORDS)
    central.start()
    network = NetworkLink(central.port)
    await network.restore()
    (tmp_path / "pi").mkdir()
    pi = Broker(tmp_path / "pi", free_port())
    pi.conf.write_text(pi.conf.read_text() + "max_queued_messages 100000\n" + "".join(
        bridge_block(bed, central, PASSWORDS[bed], network.port) for bed in BEDS))
    pi.start()
    yield central, pi, network
    pi.stop()
    await network.cut()
    central.stop()


async def test_two_beds_bridged_through_an_outage_are_stored_exactly_once(
        farm: Any, farm_db: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    central, pi, network = farm
    ingesters = [Ingester(IngestOptions(dsn=farm_db, host="127.0.0.1", port=central.port,
                                        username="farm-ingest",
                                        password=PASSWORDS["farm-ingest"],
                                        ca_file=central.ca, client_id=f"ingest-{n}",
                                        retry_s=0.2))
                 for n in (1, 2)]  # a second ingester on the same store writes nothing twice
    for ingester in ingesters:
        ingester.start()
    await until(lambda: all(i.stats.connected for i in ingesters), 10, "the ingesters")
    apps, events = [], {bed: [] for bed in BEDS}
    try:
        for bed in BEDS:
            text = config_toml(tmp_path / bed, pi.port).replace(f'id = "{GARDEN}"',
                                                                f'id = "{bed}"')
            import tomllib

            config = parse_config(tomllib.loads(text), bed, env={})
            app = await build_app(config, clock=SimClock(local(29, 23, 30), rate=0.0,
                                                         auto_advance=True))
            app.report.add_listener(events[bed].append)
            apps.append(app)
        for app in apps:
            await app.start()
        # the farm's network goes down once the first rows are in, while the gardens work:
        # the bridges lose the central broker, the ingesters stay connected to it
        await until(lambda: counts(farm_db, "bed-a")["events"] > 0, 30, "the first rows")
        await network.cut()
        down_at = {bed: len(events[bed]) for bed in BEDS}
        await until(lambda: all(len(events[b]) > down_at[b] + 20 for b in BEDS), 30,
                    "work while the farm is cut off")
        stored_while_down = counts(farm_db, "bed-a")["events"]
        await asyncio.sleep(1.0)
        assert counts(farm_db, "bed-a")["events"] == stored_while_down  # nothing got through
        await network.restore()
        # then the central broker itself restarts (the sessions and their queues persist)
        await until(lambda: counts(farm_db, "bed-a")["events"] > stored_while_down, 30,
                    "the bridge back")
        central.stop()
        down_at = {bed: len(events[bed]) for bed in BEDS}
        await until(lambda: all(len(events[b]) > down_at[b] + 20 for b in BEDS), 30,
                    "work while the central broker is down")
        central.start()
        await until(lambda: all(a.journal.task_status(1, "estimate@31") == "done"
                                for a in apps), 90, "two days of both gardens")
    finally:
        for app in apps:
            await app.stop("test over")
    published = {bed: len(events[bed]) for bed in BEDS}
    # everything published on the Pi reaches the store once the bridge is back
    await until(lambda: all(counts(farm_db, b)["events"] == published[b] for b in BEDS), 60,
                "every event in the store")
    for ingester in ingesters:
        ingester.stop()
    for bed, app in zip(BEDS, apps, strict=True):
        stored = counts(farm_db, bed)
        assert stored["events"] == published[bed]
        with Journal(app.config.journal_path) as journal:  # the garden's own record
            doses, metrics = journal.rows("doses"), journal.rows("metrics")
        assert stored["doses"] == len(doses) > 0
        assert stored["states"] == len(metrics) > 0
        assert stored["prunes"] == len({e["key"] for e in events[bed]
                                         if e["type"] == "pruned"}) > 0
        with psycopg.connect(farm_db) as conn:
            keys = {r[0] for r in conn.execute("SELECT action_key FROM doses WHERE bed = %s",
                                                (bed,))}
            assert keys == {r["action_key"] for r in doses}
            state, availability = conn.execute("SELECT state, availability FROM beds WHERE "
                                               "bed = %s", (bed,)).fetchone()
            assert availability == "offline" and state["state"] in ("stopping", "idle")
    assert sum(i.stats.committed for i in ingesters) >= 2 * sum(published.values())
    # a replay of every event by the bed's own account writes nothing
    before = counts(farm_db, "bed-a")
    replay = client(central, "bed-a", "replay")
    replay.connect("127.0.0.1", central.port)
    replay.loop_start()
    sent = [replay.publish("polyprune/bed-a/event", json.dumps(e), qos=1)
            for e in events["bed-a"]]
    for info in sent:
        info.wait_for_publish(10)
    replay.disconnect()
    replay.loop_stop()
    again = Ingester(IngestOptions(dsn=farm_db, host="127.0.0.1", port=central.port,
                                   username="farm-ingest", password=PASSWORDS["farm-ingest"],
                                   ca_file=central.ca, client_id="ingest-1"))
    again.start()  # ingest-1's session kept the replay while it was away
    await until(lambda: again.stats.committed >= len(sent), 30, "the replay")
    again.stop()
    assert counts(farm_db, "bed-a") == before
    # the farm's report, from the store
    from edge.cli import main

    assert main(["farm", "report", "--db", farm_db, "--out", str(tmp_path / "report")]) == 0
    printed = capsys.readouterr().out
    assert "bed-a" in printed and "bed-b" in printed and "lowest diversity" in printed
    for name in ("farm_table_ii.md", "farm_table_ii.csv", "series.csv", "farm.png"):
        assert (tmp_path / "report" / name).is_file(), name
    table = (tmp_path / "report" / "farm_table_ii.csv").read_text().splitlines()
    assert table[0].startswith("plant type,paper 1L,paper 1R,bed-a (c1 d") and \
        table[0].endswith(",farm mean")
    assert main(["farm", "report", "--db", farm_db, "--bed", "bed-z"]) == 2
    assert "no bed bed-z in the store (beds: bed-a, bed-b)" in capsys.readouterr().err


async def test_commands_flow_to_a_bed_only_from_the_farm_operator(farm: Any) -> None:
    central, pi, _ = farm
    seen: list[str] = []
    local_client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id="pi-service")
    local_client.on_message = lambda c, u, m: seen.append(f"{m.topic} {m.payload.decode()}")
    local_client.connect("127.0.0.1", pi.port)
    local_client.subscribe("polyprune/+/cmd/+", qos=1)
    local_client.loop_start()
    try:
        await asyncio.sleep(1.0)  # the bridges connected and subscribed on the central
        for user, topic in (("bed-b", "polyprune/bed-a/cmd/prune"),  # another bed's
                            ("bed-a", "polyprune/bed-a/cmd/prune"),  # a bed itself
                            ("farm-ingest", "polyprune/bed-a/cmd/prune"),
                            ("farm-operator", "polyprune/bed-a/cmd/irrigate")):
            sender = client(central, user, f"sender-{user}")
            sender.connect("127.0.0.1", central.port)
            sender.loop_start()
            sender.publish(topic, json.dumps({"from": user}), qos=1).wait_for_publish(10)
            sender.disconnect()
            sender.loop_stop()
        await until(lambda: seen, 10, "the operator's command on the Pi")
        await asyncio.sleep(0.5)
    finally:
        local_client.loop_stop()
        local_client.disconnect()
    assert seen == ['polyprune/bed-a/cmd/irrigate {"from": "farm-operator"}']


def test_migrations_are_numbered_applied_once_and_refuse_a_newer_store(farm_db: str
                                                                       ) -> None:
    from edge.farm.store import StoreError

    with psycopg.connect(farm_db, autocommit=True) as conn:
        assert schema_version(conn) == 0
        assert migrate(conn) == [v for v, _, _ in MIGRATIONS]
        assert migrate(conn) == [] and schema_version(conn) == MIGRATIONS[-1][0]
        conn.execute("INSERT INTO schema_migrations (version, description) VALUES (99, 'x')")
        with pytest.raises(StoreError, match="newer than this polyprune"):
            migrate(conn)


def test_malformed_messages_are_refused_and_the_rest_written(farm_db: str) -> None:
    event = {"type": "irrigated", "cycle": 1, "day": 3, "at": "2026-05-03T07:00:00+00:00",
             "plant": "kale_1", "dose_ml": 200.0, "key": "c1/d3/kale_1/irrigate",
             "event_id": "e1"}
    messages = [Message("polyprune/b1/event", b"{not json"),
                Message("polyprune/b1/event", b'{"type": "x"}'),  # no time
                Message("polyprune/b1/event", json.dumps(event).encode()),
                Message("polyprune/b1/event", json.dumps(event).encode()),  # a duplicate
                Message("other/b1/event", b"{}")]
    old_garden = json.dumps({"type": "captured", "cycle": 1, "day": 3,  # no event_id yet
                             "at": "2026-05-03T17:00:00+00:00"}).encode()
    messages += [Message("polyprune/b1/event", old_garden)] * 2  # keyed by its payload
    messages += [Message("polyprune/b1/event", json.dumps({**event, "at": "2026-05-03"
                                                           "T07:00:00"}).encode()),
                 Message("polyprune/b1/event", json.dumps({**event, "type": "a\x00b"})
                         .encode()),
                 Message("polyprune/b1/event", json.dumps({**event, "day": 2**40}).encode())]
    rows = rows_of(messages)
    assert len(rows.refused) == 5 and "JSONDecodeError" in rows.refused[0]
    assert "has no time zone" in rows.refused[2] and "NUL" in rows.refused[3]
    assert "not a day or cycle number" in rows.refused[4]
    with psycopg.connect(farm_db, autocommit=True) as conn:
        migrate(conn)
        assert write(conn, rows) == 3  # two events, one dose; the duplicates are nothing
        assert write(conn, rows) == 0
        dose = conn.execute("SELECT action_key, dose_ml FROM doses").fetchall()
    assert dose == [("c1/d3/kale_1/irrigate", 200.0)]


def test_the_commands_say_what_is_wrong_in_one_line(capsys: pytest.CaptureFixture[str],
                                                    farm_db: str) -> None:
    from edge.cli import main

    port = free_port()  # nothing listens there
    assert main(["farm", "migrate", "--db", f"host=127.0.0.1 port={port} user=x "
                 "connect_timeout=2"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("polyprune: --db: cannot connect to the store:") and "\n" not in err
    assert main(["farm", "migrate", "--db", farm_db]) == 0
    assert f"store at schema {MIGRATIONS[-1][0]} (applied 1, 2)" in capsys.readouterr().out
    assert main(["farm", "report", "--db", farm_db]) == 2
    assert "no estimated day of any bed yet" in capsys.readouterr().err


def test_the_ingest_command_runs_until_sigterm(farm: Any, farm_db: str, tmp_path: Path
                                               ) -> None:
    """`polyprune farm ingest` as the service runs it: TLS, the account's password from a
    file; SIGTERM writes what was received and says so."""
    import signal
    import subprocess
    import sys

    central, _, _ = farm
    secret = tmp_path / "ingest-password"
    secret.write_text(PASSWORDS["farm-ingest"] + "\n")
    proc = subprocess.Popen(
        [sys.executable, "-m", "edge.cli", "farm", "ingest", "--db", farm_db, "--broker",
         f"127.0.0.1:{central.port}", "--ca-file", str(central.ca), "--username",
         "farm-ingest", "--password-file", str(secret), "--client-id", "cli-ingest"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        assert proc.stdout.readline().startswith("ingesting polyprune/+/event")
        sender = client(central, "bed-a", "cli-sender")
        sender.connect("127.0.0.1", central.port)
        sender.loop_start()
        event = {"type": "irrigated", "cycle": 1, "day": 4, "at": "2026-05-04T07:00:00+00:00",
                 "plant": "kale_1", "dose_ml": 150.0, "key": "c1/d4/kale_1/irrigate",
                 "event_id": "cli-1"}
        sender.publish("polyprune/bed-a/event", json.dumps(event), qos=1).wait_for_publish(10)
        sender.disconnect()
        sender.loop_stop()
        deadline = time.monotonic() + 20
        while counts(farm_db, "bed-a")["doses"] == 0:
            assert time.monotonic() < deadline, "the command wrote nothing"
            time.sleep(0.1)
    finally:
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    assert "stopped: 1 messages written (2 new rows, 0 refused)" in out


def test_a_message_the_store_refuses_does_not_hold_up_the_rest(farm_db: str) -> None:
    """Python's JSON reads 1e999 as infinity, which PostgreSQL's jsonb refuses: the batch
    is written message by message, that one refused, the others stored."""
    good = {"type": "captured", "cycle": 1, "day": 5, "at": "2026-05-05T17:00:00+00:00",
            "event_id": "ok-1"}
    poison = b'{"type": "captured", "cycle": 1, "day": 5, "at": "2026-05-05T17:01:00+00:00",' \
             b' "event_id": "bad-1", "exposure": 1e999}'
    ingester = Ingester(IngestOptions(dsn=farm_db, client_id="unit"))
    ingester._connect_db()
    try:
        ingester._commit([(1, 0, Message("polyprune/b1/event", json.dumps(good).encode())),
                          (2, 0, Message("polyprune/b1/event", poison))])
    finally:
        ingester._conn.close()
    assert ingester.stats.refused == 1 and ingester.stats.committed == 2
    with psycopg.connect(farm_db) as conn:
        assert [r[0] for r in conn.execute("SELECT event_id FROM events")] == ["ok-1"]
