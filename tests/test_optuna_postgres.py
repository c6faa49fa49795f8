"""A distributed Optuna sweep on a real PostgreSQL server: two worker processes on one study, then ``--trial-id``.

The server is conftest.py's ``postgres_url`` (a localhost server of the session's own). The workers are what the
README tells users to start on several machines: the same command with the same ``--storage`` and ``--study-name``.
"""

import subprocess
import sys
from pathlib import Path

import optuna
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
