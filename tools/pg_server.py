"""A private PostgreSQL server for the farm's tests and benchmark: `initdb` into a fresh
folder, started on a free port of 127.0.0.1 with trust authentication (user postgres).

PostgreSQL comes from Debian's packages (`postgresql`); as root it runs as the postgres
account, since PostgreSQL refuses to run as root.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

from tools.bench_estop import free_port


class PostgresUnavailable(RuntimeError):
    """The server's programs are missing (the message says which package)."""


def pg_program(name: str) -> str | None:
    """The path of a PostgreSQL program (on PATH or in /usr/lib/postgresql/<v>/bin)."""
    found = shutil.which(name)
    if found:
        return found
    candidates = sorted(glob.glob(f"/usr/lib/postgresql/*/bin/{name}"))
    return candidates[-1] if candidates else None


@dataclass
class PostgresServer:
    """A running server on 127.0.0.1:`port`; `stop()` ends it and removes its folder."""

    port: int
    folder: Path
    as_user: list[str]
    pg_ctl: str

    def dsn(self, dbname: str = "postgres") -> str:
        """The libpq connection string of database `dbname`."""
        return f"host=127.0.0.1 port={self.port} user=postgres dbname={dbname}"

    def stop(self) -> None:
        subprocess.run([*self.as_user, self.pg_ctl, "-D", str(self.folder / "data"), "-m",
                        "fast", "-w", "stop"], capture_output=True, timeout=60)
        shutil.rmtree(self.folder, ignore_errors=True)


def start_postgres(*, durable: bool = False) -> PostgresServer:
    """initdb and start a server; `durable`: keep fsync on (a benchmark's figures)."""
    initdb, pg_ctl = pg_program("initdb"), pg_program("pg_ctl")
    if initdb is None or pg_ctl is None:
        raise PostgresUnavailable("PostgreSQL's server programs (initdb, pg_ctl: Debian's "
                                  "postgresql package) are not installed")
    folder = Path(tempfile.mkdtemp(prefix="polyprune-pg-"))
    as_user: list[str] = []
    if os.geteuid() == 0:
        runuser = shutil.which("runuser")
        if runuser is None:
            raise PostgresUnavailable("running as root without runuser: PostgreSQL "
                                      "refuses to run as root")
        shutil.chown(folder, "postgres")
        as_user = [runuser, "-u", "postgres", "--"]
    os.chmod(folder, 0o700)
    data = folder / "data"
    done = subprocess.run([*as_user, initdb, "-D", str(data), "-U", "postgres",
                           "--auth=trust", "-E", "UTF8", "--no-instructions"],
                          capture_output=True, text=True, timeout=120)
    if done.returncode != 0:
        raise RuntimeError(f"initdb failed: {done.stderr.strip()}")
    port = free_port()
    options = (f"-c port={port} -c listen_addresses=127.0.0.1 "
               f"-c unix_socket_directories={folder}" + ("" if durable else " -c fsync=off"))
    started = subprocess.run([*as_user, pg_ctl, "-D", str(data), "-o", options, "-l",
                              str(folder / "log"), "-w", "-t", "60", "start"],
                             capture_output=True, text=True, timeout=90)
    if started.returncode != 0:
        log = (folder / "log").read_text() if (folder / "log").exists() else ""
        raise RuntimeError(f"PostgreSQL did not start: {started.stderr.strip()} {log[-500:]}")
    return PostgresServer(port, folder, as_user, pg_ctl)
