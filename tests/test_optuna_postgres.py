"""A distributed Optuna sweep on a real PostgreSQL server: two worker processes on one study, then ``--trial-id``.

The server is started here from Debian's ``postgresql`` binaries (``/usr/lib/postgresql/<version>/bin``) on a
temporary data directory and a free localhost port, with trust authentication; as root it runs as the
``postgres`` user (PostgreSQL refuses to run as root). The workers are what the README tells users to start
on several machines: the same command with the same ``--storage`` and ``--study-name``.
"""

import glob
import os
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator
from pathlib import Path

import optuna
import pytest
from test_zoo import (
    ALGOS,
    IDP,
    cheap_random_seeds,
    check_model_has_trial_params,
    check_trials,
    optimize_args,
    run_folder,
    saved_config,
    zoo,
    zoo_together,
)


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


@pytest.fixture(scope="module")
def postgres_url() -> Iterator[str]:
    """``postgresql+psycopg2://postgres@localhost:<port>/sweep`` on a server of its own, stopped and deleted afterwards."""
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

    run("initdb", "-D", str(data), "-U", "postgres", "--auth=trust", "-E", "UTF8", "--no-sync")
    server_options = f"-p {port} -c listen_addresses=localhost -k {root} -c fsync=off"  # a throwaway server
    run("pg_ctl", "-D", str(data), "-o", server_options, "-l", str(root / "server.log"), "-w", "start")
    try:
        run("createdb", "-h", "localhost", "-p", str(port), "-U", "postgres", "sweep")
        # SQLAlchemy 2.1 maps a bare postgresql:// to psycopg 3; the postgres extra installs psycopg2.
        yield f"postgresql+psycopg2://postgres@localhost:{port}/sweep"
    finally:
        run("pg_ctl", "-D", str(data), "-m", "immediate", "-w", "stop")
        shutil.rmtree(root, ignore_errors=True)


def test_two_workers_share_one_study_then_train_the_best(postgres_url, tmp_path):
    # Optuna's schema is created once, before the workers: two workers creating it at the same moment on an
    # empty database collide (duplicate key on the enum type studydirection; optuna/optuna#1092).
    optuna_cli = Path(sys.executable).with_name("optuna")
    create = [str(optuna_cli), "create-study", "--storage", postgres_url, "--study-name", "s", "--direction", "maximize"]
    subprocess.run([*create, "--skip-if-exists"], check=True, capture_output=True, timeout=120)
    seeds = cheap_random_seeds("softcon", n_trials=2, count=2)  # a different stream of trials per worker
    zoo_together(*(("train", *optimize_args("softcon", tmp_path / f"worker{seed}", postgres_url, seed)) for seed in seeds))
    study = optuna.load_study(study_name="s", storage=postgres_url)
    check_trials(study, n_trials=4)
    assert len({trial.params["tolerance"] for trial in study.trials}) == 4  # each worker sampled its own

    best = study.best_trial
    zoo("train", "--algo", "softcon", "--env", IDP, "-f", str(tmp_path / "best"), "-n", "64", "--seed", "0",
        "--storage", postgres_url, "--study-name", "s", "--trial-id", str(best.number), "-params", "n_envs:1")  # fmt: skip
    run = run_folder(tmp_path / "best", "softcon")
    config = saved_config(run)
    assert config["tolerance"] == best.params["tolerance"]
    assert config["n_steps"] == 2 ** best.params["n_steps_pow"]
    check_model_has_trial_params(ALGOS["softcon"].load(run / f"{IDP}.zip"), best)
