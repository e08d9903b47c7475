"""`polyprune farm migrate | ingest | report`: the farm's store of every bed.

    polyprune farm migrate --db DSN
    polyprune farm ingest --db DSN --broker HOST[:PORT] [--ca-file F] [--username U]
                          [--password-file F] [--client-id ID]
    polyprune farm report --db DSN [--bed B ...] [--cycle N] [--out DIR]

DSN is a libpq connection string or URI (`postgresql://farm@db.lan/polyprune`; the
password from PGPASSWORD or ~/.pgpass). They need the farm extra: pip install -e '.[farm]'.
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from edge.errors import UserError

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add `farm` and its subcommands."""
    text = "a farm of beds: the central store (PostgreSQL) and its reports"
    farm = subparsers.add_parser("farm", help=text, description=text)
    sub = farm.add_subparsers(dest="farm_command", required=True, parser_class=type(farm))
    migrate = sub.add_parser("migrate", help="create or upgrade the store's tables",
                             description="Apply the store's numbered migrations not yet "
                                         "applied; print the schema version.")
    _db(migrate)
    migrate.set_defaults(func=_migrate)
    ingest = sub.add_parser(
        "ingest", help="write every bed's states, events, prunes and doses into the store",
        description="Subscribe to the central broker's garden topics with a persistent "
                    "session and write each message into the store, keyed by its "
                    "idempotency key (a replay writes nothing twice). Runs until SIGTERM "
                    "or Ctrl-C.")
    _db(ingest)
    ingest.add_argument("--broker", default="localhost:1883",
                        help="the central broker, HOST[:PORT] (default localhost:1883)")
    ingest.add_argument("--ca-file", type=Path, help="CA certificate: connect with TLS")
    ingest.add_argument("--username", help="the broker account (default: none)")
    ingest.add_argument("--password-file", type=Path,
                        help="a file holding the account's password")
    ingest.add_argument("--client-id", default="polyprune-farm-ingest",
                        help="the session's client id; a second ingester needs its own "
                             "(default polyprune-farm-ingest)")
    ingest.add_argument("--prefix", default="polyprune",
                        help="the gardens' topic prefix (default polyprune)")
    ingest.set_defaults(func=_ingest)
    report = sub.add_parser("report", help="every bed's day-final Table II and curves",
                            description="Per bed, its cycle's last day beside the paper's "
                                        "1L / 1R, cuts and water, then the farm's mean and "
                                        "worst bed; with --out, the table, the series and "
                                        "a plot of diversity and coverage over time.")
    _db(report)
    report.add_argument("--bed", action="append", dest="beds",
                        help="only this bed (repeat; default: every bed)")
    report.add_argument("--cycle", type=int, help="this cycle (default: each bed's latest)")
    report.add_argument("--out", type=Path, help="folder for the files (default: print only)")
    report.set_defaults(func=_report)


def _db(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--db", required=True,
                        help="the store: a libpq connection string or postgresql:// URI")


def connect(dsn: str) -> Any:
    """An autocommit connection to the store (UserError naming what failed)."""
    try:
        import psycopg
    except ImportError:
        raise UserError("the farm commands need psycopg: pip install -e '.[farm]'") from None
    try:
        return psycopg.connect(dsn, autocommit=True, connect_timeout=10)
    except psycopg.Error as exc:
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise UserError(f"--db: cannot connect to the store: {message}") from None


def _migrate(args: argparse.Namespace) -> int:
    from edge.farm.store import StoreError, migrate, schema_version

    with connect(args.db) as conn:
        try:
            applied = migrate(conn)
        except StoreError as exc:
            raise UserError(str(exc)) from None
        version = schema_version(conn)
    print(f"store at schema {version}" + (f" (applied {', '.join(map(str, applied))})"
                                          if applied else " (nothing to apply)"))
    return 0


def _broker(text: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":") if ":" in text else (text, "", "1883")
    try:
        return host, int(port)
    except ValueError:
        raise UserError(f"--broker {text}: the port is not a number") from None


def _ingest(args: argparse.Namespace) -> int:
    from edge.farm.ingest import Ingester, IngestOptions
    from edge.farm.store import StoreError

    connect(args.db).close()  # a clear error before anything starts
    host, port = _broker(args.broker)
    password = None
    if args.password_file is not None:
        try:
            password = args.password_file.read_text().strip()
        except OSError as exc:
            raise UserError(f"--password-file {args.password_file}: {exc.strerror}") from None
    if args.ca_file is not None and not args.ca_file.is_file():
        raise UserError(f"--ca-file {args.ca_file}: no such file")
    ingester = Ingester(IngestOptions(dsn=args.db, host=host, port=port,
                                      username=args.username, password=password,
                                      ca_file=args.ca_file, client_id=args.client_id,
                                      prefix=args.prefix))
    done = threading.Event()
    for signum in (signal.SIGINT, signal.SIGTERM):
        signal.signal(signum, lambda *_: done.set())
    try:
        ingester.start()
    except StoreError as exc:
        raise UserError(str(exc)) from None
    waited_s = 0
    while not ingester.subscribed.wait(1.0) and not done.is_set():
        waited_s += 1
        if waited_s == 30:
            print(f"polyprune: the central broker {host}:{port} does not answer yet: "
                  "retrying", file=sys.stderr, flush=True)
    if ingester.subscribed.is_set():
        print(f"ingesting {args.prefix}/+/event|state|availability from {host}:{port}",
              flush=True)
    last = time.monotonic()
    while not done.wait(1.0):
        if time.monotonic() - last >= 60:
            s = ingester.stats
            log.info("farm ingest: %d received, %d committed, %d new rows, %d refused",
                     s.received, s.committed, s.new_rows, s.refused)
            last = time.monotonic()
    ingester.stop()
    s = ingester.stats
    print(f"stopped: {s.committed} messages written ({s.new_rows} new rows, "
          f"{s.refused} refused)")
    return 0


def _report(args: argparse.Namespace) -> int:
    from edge.farm.report import load, summary_lines, write_farm_report

    with connect(args.db) as conn:
        beds = load(conn, args.beds, args.cycle)
    if not beds:
        raise UserError("the store has no estimated day of any bed yet")
    print("\n".join(summary_lines(beds)))
    if args.out is not None:
        written = write_farm_report(beds, args.out)
        print(f"written to {args.out}: {', '.join(written)}")
    return 0
