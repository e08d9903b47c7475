#!/usr/bin/env python3
"""Benchmark the farm's store: the events of `--beds` beds x `--days` days replayed at
speed through a central mosquitto into PostgreSQL by `polyprune farm ingest`'s Ingester.

Each bed's day is what a garden publishes (edge.app's event documents): a dose event per
plant, the capture, the day's state estimate with its per-type shares, the day summary,
two retained state documents, and on prune days (30, 35, ..., 55) six cuts. Publishers
send them as fast as the broker takes them (QoS 1); the ingester writes them in batches
and acknowledges after each commit. Prints messages and rows per second from the first
publish to the last commit, the end-to-end lag (publish -> commit) median, 95th percentile
and worst, and the store's size per bed and cycle.

    python tools/bench_farm.py [--beds 100] [--days 60] [--publishers 4] [--db DSN]

Without --db it starts its own PostgreSQL (Debian's postgresql, fsync on) and mosquitto.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

from edge.farm.ingest import Ingester, IngestOptions
from edge.farm.store import Message
from edge.garden.types import plant_catalog
from tools.bench_estop import free_port, start_broker
from tools.pg_server import start_postgres

PLANTS = 20
PRUNE_DAYS = range(30, 56, 5)
CUTS_PER_SESSION = 6


def day_messages(bed: str, day: int) -> list[tuple[str, dict[str, Any], bool]]:
    """(topic, document, retain) of one bed's day, as a garden publishes them."""
    base, at = f"polyprune/{bed}", f"2026-05-{1 + (day - 1) % 28:02d}T07:00:00+00:00"
    types = plant_catalog().names

    def event(kind: str, **fields: Any) -> tuple[str, dict[str, Any], bool]:
        return (f"{base}/event", {"type": kind, "cycle": 1, "at": at, "day": day,
                                  "event_id": uuid.uuid4().hex, **fields}, False)

    out = [(f"{base}/state", {"state": "irrigating", "cycle": 1, "cycle_day": day}, True)]
    out += [event("irrigated", plant=f"{types[i % 10]}_{i // 10 + 1}", dose_ml=200.0,
                  key=f"c1/d{day}/{types[i % 10]}_{i // 10 + 1}/irrigate")
            for i in range(PLANTS)]
    out.append(event("captured", path=f"/var/lib/polyprune/images/c1/d{day:03d}/0900.jpg"))
    out.append(event("state estimated", coverage=min(0.95, day / 60), diversity=0.9,
                     normalised={t: 0.1 for t in types}))
    if day in PRUNE_DAYS:
        out += [event("pruned", plant=f"{types[i]}_1", key=f"c1/d{day}/{types[i]}_1/prune",
                      tool="rotary", point_cm=[10.0 * i, 20.0], leaf_gone=True)
                for i in range(CUTS_PER_SESSION)]
    out.append(event("day summary", water_ml=PLANTS * 200.0))
    out.append((f"{base}/state", {"state": "idle", "cycle": 1, "cycle_day": day}, True))
    return out


def publish(port: int, beds: list[str], days: int, sent: dict[str, float],
            lock: threading.Lock, rate_per_s: float | None = None,
            first_day: int = 1) -> int:
    """Publish days `first_day`..`days` of `beds` (day by day, bed by bed), as fast as
    the broker takes them or at `rate_per_s`; the messages sent."""
    client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"bench-{uuid.uuid4().hex}")
    client.max_inflight_messages_set(200)
    client.max_queued_messages_set(0)
    client.connect("127.0.0.1", port)
    client.loop_start()
    count = 0
    last = None
    start = time.perf_counter()
    for day in range(first_day, days + 1):
        for bed in beds:
            for topic, doc, retain in day_messages(bed, day):
                if rate_per_s is not None:  # paced: a live farm's steady flow
                    wait = start + count / rate_per_s - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
                if "event_id" in doc:
                    with lock:
                        sent[doc["event_id"]] = time.perf_counter()
                last = client.publish(topic, json.dumps(doc), qos=1, retain=retain)
                count += 1
    if last is not None:
        last.wait_for_publish(120)
    client.disconnect()
    client.loop_stop()
    return count


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--beds", type=int, default=100)
    parser.add_argument("--days", type=int, default=60)
    parser.add_argument("--publishers", type=int, default=4)
    parser.add_argument("--db", help="an existing store (default: a private server)")
    parser.add_argument("--steady-rate", type=float, default=500.0,
                        help="then one more day of every bed at this many messages/s, "
                             "for the lag of a steady flow (default 500)")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="polyprune-bench-farm-"))
    server = None
    if args.db is None:
        server = start_postgres(durable=True)
        dsn = server.dsn()
    else:
        dsn = args.db
    port = free_port()
    broker = start_broker(folder, port, "max_queued_messages 1000000\n"
                                        "max_inflight_messages 500\n")
    sent: dict[str, float] = {}
    lags: list[float] = []
    lock = threading.Lock()
    totals = {"messages": 0, "rows": 0}
    done = threading.Event()
    expected = args.beds * sum(len(day_messages("x", d)) for d in range(1, args.days + 1))
    last_commit = [0.0]

    def committed(messages: list[Message], new: int) -> None:
        now = time.perf_counter()
        for m in messages:
            if m.topic.endswith("/event"):
                with lock:
                    at = sent.get(json.loads(m.payload)["event_id"])
                if at is not None:
                    lags.append(now - at)
        totals["messages"] += len(messages)
        totals["rows"] += new
        last_commit[0] = now
        if totals["messages"] >= expected:
            done.set()

    ingester = Ingester(IngestOptions(dsn=dsn, host="127.0.0.1", port=port,
                                      client_id="bench-ingest", on_commit=committed))
    try:
        ingester.start()
        deadline = time.monotonic() + 10
        while not ingester.stats.connected and time.monotonic() < deadline:
            time.sleep(0.05)
        beds = [f"bed-{n:03d}" for n in range(args.beds)]
        groups = [beds[k::args.publishers] for k in range(args.publishers)]
        t0 = time.perf_counter()
        threads = [threading.Thread(target=publish, args=(port, g, args.days, sent, lock))
                   for g in groups if g]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        published_s = time.perf_counter() - t0
        if not done.wait(600):
            print(f"only {totals['messages']} of {expected} messages were committed",
                  file=sys.stderr)
            return 1
        total_s = last_commit[0] - t0
        burst_lags, burst_rows, burst_batches = sorted(lags), totals["rows"], \
            ingester.stats.batches
        lags.clear()
        # a steady flow below the ingest rate: the lag a live farm sees
        steady = args.beds * len(day_messages("x", args.days + 1))
        expected += steady
        done.clear()
        steady_t0 = time.perf_counter()
        publish(port, beds, args.days + 1, sent, lock, args.steady_rate, args.days + 1)
        if not done.wait(120):
            print("the steady phase was not committed", file=sys.stderr)
            return 1
        steady_s = time.perf_counter() - steady_t0
        import psycopg

        with psycopg.connect(dsn) as conn:
            size = conn.execute("SELECT sum(pg_total_relation_size(c)) FROM unnest(ARRAY["
                                "'events', 'states', 'prunes', 'doses', 'beds']::regclass[])"
                                " AS c").fetchone()[0]
            rows = {t: conn.execute(f"SELECT count(*) FROM {t}").fetchone()[0]
                    for t in ("events", "states", "prunes", "doses")}
    finally:
        ingester.stop()
        broker.terminate()
        broker.wait(10)
        if server is not None:
            server.stop()
        shutil.rmtree(folder, ignore_errors=True)
    lags.sort()
    expected -= steady
    print(f"{args.beds} beds x {args.days} days: {expected} messages published in "
          f"{published_s:.1f} s ({expected / published_s:.0f}/s, {args.publishers} "
          f"publishers); all committed after {total_s:.1f} s")
    print(f"ingest: {expected / total_s:.0f} messages/s, {burst_rows / total_s:.0f} "
          f"rows/s ({burst_rows} rows in {burst_batches} transactions; the store after the "
          "steady day: " + ", ".join(f"{k} {v}" for k, v in rows.items()) + ")")
    for what, found in (("replayed at speed (a backlog builds)", burst_lags),
                        (f"steady {args.steady_rate:.0f} messages/s ({steady} messages in "
                         f"{steady_s:.1f} s)", lags)):
        print(f"end-to-end lag (publish call -> commit), {what}: median "
              f"{statistics.median(found):.3f} s, p95 {found[int(0.95 * (len(found) - 1))]:.3f}"
              f" s, worst {found[-1]:.3f} s")
    print(f"store: {size / 2**20:.1f} MiB, {size / args.beds / 2**10:.0f} KiB per bed and "
          f"{args.days}-day cycle")
    return 0


if __name__ == "__main__":
    sys.exit(main())
