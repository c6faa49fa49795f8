import glob
import os
import shutil
import socket
import subprocess
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest
import torch as th
from helpers import controller_demos

from sb3_softconstraint import Demonstrations

# Tiny networks on 2 cores: torch's intra-op threads only add contention.
th.set_num_threads(1)
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True)
def _isolated_cwd(tmp_path, monkeypatch):
    """Every test runs in its own directory, so logs and checkpoints never leak between tests."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture(scope="module")
def pendulum_demos() -> Demonstrations:
    # An energy-pumping controller: torque along the angular velocity, saturated.
    return controller_demos("Pendulum-v1", 400, lambda obs: np.array([2.0 if obs[2] >= 0 else -2.0], dtype=np.float32))


@pytest.fixture(scope="module")
def cartpole_demos() -> Demonstrations:
    return controller_demos("CartPole-v1", 300, lambda obs: int(obs[2] + 0.5 * obs[3] > 0))


def postgres_bin() -> Path | None:
    """The directory of ``initdb`` / ``pg_ctl``: Debian's versioned one, else the ``PATH``'s."""
    for candidate in sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True):
        if (Path(candidate) / "pg_ctl").is_file():
            return Path(candidate)
    pg_ctl = shutil.which("pg_ctl")
    return Path(pg_ctl).parent if pg_ctl else None


def free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("localhost", 0))
        return probe.getsockname()[1]


@pytest.fixture(scope="session")
def postgres_server() -> Iterator[Callable[[str], str]]:
    """A PostgreSQL server of the session's own on localhost, stopped and deleted afterwards; yields ``new_database(name)``
    returning ``postgresql+psycopg2://postgres@localhost:<port>/<name>``.

    Started from Debian's ``postgresql`` binaries (``/usr/lib/postgresql/<version>/bin``) on a temporary data
    directory and a free port, listening on localhost only, with trust authentication; as root it runs as the
    ``postgres`` user (PostgreSQL refuses to run as root). Skips where the binaries are missing.
    """
    bin_dir = postgres_bin()
    if bin_dir is None:
        pytest.skip("PostgreSQL server binaries (initdb, pg_ctl) not found: apt-get install postgresql")
    # Not under pytest's tmp_path: its parents are private to root, and the server runs as `postgres`.
    root = Path(tempfile.mkdtemp(prefix="sb3sc_postgres_"))
    as_server_user: list[str] = []
    if os.geteuid() == 0:
        shutil.chown(root, user="postgres")
        as_server_user = ["runuser", "-u", "postgres", "--"]
    data, port = root / "data", free_port()

    def run(tool: str, *args: str) -> None:
        subprocess.run([*as_server_user, str(bin_dir / tool), *args], check=True, capture_output=True, timeout=120)

    def new_database(name: str) -> str:
        run("createdb", "-h", "localhost", "-p", str(port), "-U", "postgres", name)
        # SQLAlchemy 2.1 maps a bare postgresql:// to psycopg 3; the postgres extra installs psycopg2.
        return f"postgresql+psycopg2://postgres@localhost:{port}/{name}"

    run("initdb", "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-sync")
    server_options = f"-p {port} -c listen_addresses=localhost -k {root} -c fsync=off"  # a throwaway server
    run("pg_ctl", "-D", str(data), "-o", server_options, "-l", str(root / "server.log"), "-w", "start")
    try:
        yield new_database
    finally:
        run("pg_ctl", "-D", str(data), "-m", "immediate", "-w", "stop")
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope="module")
def postgres_url(postgres_server, request) -> str:
    """A database of the test module's own on the session's PostgreSQL server."""
    return postgres_server(request.module.__name__.rsplit(".", 1)[-1].lower())
