"""A real PostgreSQL server and real mosquitto brokers for the farm's tests.

PostgreSQL comes from Debian's packages (`tools/dev test` installs `postgresql`); the
tests start their own server in a private folder on a free port, and skip with the
reason only when its programs cannot be found. The farm's central broker runs the
shipped `deploy/farm/central.conf` and `central.acl` with a TLS certificate made here.
"""

from __future__ import annotations

import asyncio
import contextlib
import getpass
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.app.conftest import Broker, free_port
from tools.pg_server import PostgresServer, PostgresUnavailable, start_postgres

DEPLOY = Path(__file__).resolve().parents[2] / "deploy" / "farm"


@pytest.fixture(scope="session")
def postgres() -> Iterator[PostgresServer]:
    """One PostgreSQL server for the session."""
    try:
        server = start_postgres()
    except PostgresUnavailable as exc:
        pytest.skip(f"{exc}, and `tools/dev test` could not install them")
    yield server
    server.stop()


@pytest.fixture
def farm_db(postgres: PostgresServer, request: pytest.FixtureRequest) -> str:
    """A fresh, empty database for one test; its DSN."""
    import psycopg

    name = "t_" + "".join(c if c.isalnum() else "_" for c in request.node.name)[:50].lower()
    with psycopg.connect(postgres.dsn(), autocommit=True) as conn:
        conn.execute(f'DROP DATABASE IF EXISTS "{name}"')
        conn.execute(f'CREATE DATABASE "{name}"')
    return postgres.dsn(name)


def make_certificate(folder: Path) -> tuple[Path, Path, Path]:
    """A CA and a server certificate for 127.0.0.1 (openssl); (ca, cert, key)."""
    openssl = shutil.which("openssl")
    if openssl is None:
        pytest.skip("openssl is not installed: cannot make the TLS certificate")
    ca_key, ca, key, csr, cert = (folder / n for n in ("ca.key", "ca.crt", "farm.key",
                                                       "farm.csr", "farm.crt"))
    ext = folder / "san.ext"
    ext.write_text("subjectAltName=IP:127.0.0.1,DNS:localhost\n")
    for args in (
        ["req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", ca_key, "-out", ca,
         "-days", "2", "-subj", "/CN=polyprune test farm CA"],
        ["req", "-newkey", "rsa:2048", "-nodes", "-keyout", key, "-out", csr, "-subj",
         "/CN=127.0.0.1"],
        ["x509", "-req", "-in", csr, "-CA", ca, "-CAkey", ca_key, "-CAcreateserial",
         "-out", cert, "-days", "2", "-extfile", ext],
    ):
        subprocess.run([openssl, *map(str, args)], check=True, capture_output=True)
    return ca, cert, key


class CentralBroker(Broker):
    """The farm's central mosquitto: the shipped central.conf and central.acl, on a free
    TLS port of 127.0.0.1, with a password file holding `accounts` (its log in `log`)."""

    def __init__(self, folder: Path, accounts: dict[str, str]) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        super().__init__(folder, free_port())
        self.folder = folder
        self.ca, cert, key = make_certificate(folder)
        passwd = folder / "farm.passwd"
        passwd.touch()
        for user, password in accounts.items():
            subprocess.run(["mosquitto_passwd", "-b", str(passwd), user, password],
                           check=True, capture_output=True)
        acl = folder / "farm.acl"
        shutil.copy(DEPLOY / "central.acl", acl)
        text = (DEPLOY / "central.conf").read_text()
        for old, new in (("/etc/mosquitto/farm.passwd", str(passwd)),
                         ("/etc/mosquitto/farm.acl", str(acl)),
                         ("/var/lib/mosquitto/", f"{folder}/"),
                         ("listener 8883", f"listener {self.port} 127.0.0.1"),
                         ("/etc/mosquitto/certs/farm.crt", str(cert)),
                         ("/etc/mosquitto/certs/farm.key", str(key))):
            assert old in text, old
            text = text.replace(old, new)
        self.conf.write_text(f"user {getpass.getuser()}\nlog_dest file {folder}/log\n{text}")


def bridge_block(bed: str, central: CentralBroker, password: str,
                 port: int | None = None) -> str:
    """The shipped deploy/farm/bridge.conf for `bed`, pointed at `central` (or at `port`,
    a proxy in front of it). The only change besides the placeholders: the bridge retries
    within 1-2 s instead of 2-30 s, so an outage of a second costs the test seconds."""
    text = (DEPLOY / "bridge.conf").read_text()
    for old, new in (("@BED@", bed), ("@FARM_HOST@", "127.0.0.1"),
                     ("@FARM_PORT@", str(port or central.port)), ("@PASSWORD@", password),
                     ("/etc/polyprune/farm-ca.crt", str(central.ca)),
                     ("restart_timeout 2 30", "restart_timeout 1 2")):
        assert old in text, old
        text = text.replace(old, new)
    return text


class NetworkLink:
    """A TCP relay on 127.0.0.1 standing for the farm's network between the Pi and the
    central broker: `cut()` drops every connection and refuses new ones, `restore()` lets
    them through again (the TLS bytes pass untouched)."""

    def __init__(self, target_port: int) -> None:
        self.port = free_port()
        self.target_port = target_port
        self._server: asyncio.Server | None = None
        self._writers: set[asyncio.StreamWriter] = set()

    async def restore(self) -> None:
        self._server = await asyncio.start_server(self._relay, "127.0.0.1", self.port)

    async def cut(self) -> None:
        if self._server is not None:
            self._server.close()
            self._server = None
        for writer in list(self._writers):
            writer.transport.abort()
        self._writers.clear()

    async def _relay(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection("127.0.0.1", self.target_port)
        except OSError:
            writer.transport.abort()
            return
        self._writers |= {writer, up_writer}

        async def pump(source: asyncio.StreamReader, sink: asyncio.StreamWriter) -> None:
            with contextlib.suppress(ConnectionError, OSError):
                while data := await source.read(65536):
                    sink.write(data)
                    await sink.drain()
            sink.transport.abort()

        await asyncio.gather(pump(reader, up_writer), pump(up_reader, writer))
        self._writers -= {writer, up_writer}
