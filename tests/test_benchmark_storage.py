"""The benchmark grid on many machines: an Optuna study on a real PostgreSQL server as the work queue.

The runs are the harness's stand-in (``SB3_SOFTCON_BENCHMARK_STANDIN``, :mod:`sb3_softconstraint.tools.benchmark.standin`):
the workers, their training subprocesses, heartbeats and final evaluations are the real code, only the zoo's
training is replaced by a deterministic writer of zoo-like logs taking a few seconds, so a run can be killed in its
middle and two executions of one grid give the same numbers.
"""

import contextlib
import csv
import os
import signal
import subprocess
import sys

import optuna
from helpers import wait_for
from optuna.trial import TrialState

from sb3_softconstraint.tools.benchmark import main as benchmark_main
from sb3_softconstraint.tools.benchmark.execution import STANDIN_ENV

IDP = "InvertedDoublePendulum-v5"
#: six runs: three methods x two seeds, 1000 steps, an evaluation every 100
GRID = ["--algos", "softcon", "ppo", "pofd", "--envs", IDP, "--seeds", "0", "1", "--budget", "1000", "--eval-freq", "100"]
#: a dead worker's run is queued again 3 s after its last heartbeat
FAST_HEARTBEAT = ["--heartbeat-interval", "1", "--grace-period", "3"]
REPORT_FILES = ("runs.csv", "table.md", "seeds.md", "iqm.md", "iqm.json", f"curves_{IDP}.png")


def grid_trials(url: str, study: str) -> list[optuna.trial.FrozenTrial]:
    return optuna.load_study(study_name=study, storage=url).get_trials(deepcopy=False)


def completed_by_run(trials) -> dict[str, list]:
    result: dict[str, list] = {}
    for trial in trials:
        if trial.state == TrialState.COMPLETE:
            result.setdefault(trial.user_attrs["run_id"], []).append(trial)
    return result


def test_enqueue_is_idempotent_and_a_larger_grid_adds_only_its_new_runs(postgres_url, tmp_path, capsys):
    where = ["--storage", postgres_url, "--study", "enqueue", "--out", str(tmp_path / "queued")]
    benchmark_main(["run", *GRID, *where])  # --storage alone only enqueues
    trials = grid_trials(postgres_url, "enqueue")
    assert len(trials) == 6 and {trial.state for trial in trials} == {TrialState.WAITING}
    assert {trial.user_attrs["algo"] for trial in trials} == {"softcon", "ppo", "pofd"}
    assert {trial.user_attrs["protocol"]["eval_freq"] for trial in trials} == {100}
    benchmark_main(["run", *GRID, *where])
    assert "0 runs queued" in capsys.readouterr().out.splitlines()[-1]
    benchmark_main(["run", *GRID[:-6], "0", "1", "2", "--budget", "1000", "--eval-freq", "100", *where])  # seed 2 too
    trials = grid_trials(postgres_url, "enqueue")
    run_ids = [trial.user_attrs["run_id"] for trial in trials]
    assert len(trials) == 9 and len(set(run_ids)) == 9
    assert {run_id for run_id in run_ids if "__s2__" in run_id} == {f"{algo}__{IDP}__default__s2__1000"
                                                                   for algo in ("softcon", "ppo", "pofd")}  # fmt: skip


def test_a_failing_run_is_recorded_with_its_error_and_queued_again_on_request(postgres_url, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(STANDIN_ENV, "0.2")
    broken = ["--algos", "ppo", "--envs", IDP, "--seeds", "0", "--budget", "1000", "--params", "standin_fail:1",
              "--variant", "broken"]  # fmt: skip
    where = ["--storage", postgres_url, "--study", "failing"]
    benchmark_main(["run", *broken, *where, "--out", str(tmp_path / "worker")])
    benchmark_main(["worker", *where, "--out", str(tmp_path / "worker"), "--no-wait"])
    (trial,) = grid_trials(postgres_url, "failing")
    assert trial.state == TrialState.FAIL
    assert "failed (exit 1)" in trial.user_attrs["error"] and "asked to fail" in trial.user_attrs["error"]  # + train.log
    capsys.readouterr()
    benchmark_main(["status", *where])
    assert "0 done, 0 running, 0 waiting, 1 failed" in capsys.readouterr().out
    benchmark_main(["run", *broken, *where, "--out", str(tmp_path / "worker")])  # without --retry-failed: nothing
    assert len(grid_trials(postgres_url, "failing")) == 1
    benchmark_main(["run", *broken, *where, "--out", str(tmp_path / "worker"), "--retry-failed"])
    assert [trial.state for trial in grid_trials(postgres_url, "failing")] == [TrialState.FAIL, TrialState.WAITING]


def _training_on(url: str, study: str, pid: int):
    """The trial the worker of process ``pid`` trains and has reported steps of, if any."""
    for trial in grid_trials(url, study):
        mine = trial.state == TrialState.RUNNING and trial.user_attrs.get("worker", "").endswith(f":{pid}")
        if mine and (trial.user_attrs.get("progress") or {}).get("steps", 0) > 0:
            return trial
    return None


def test_a_killed_workers_run_is_retried_and_the_report_equals_one_machines(postgres_url, tmp_path, monkeypatch, capsys):
    where = ["--storage", postgres_url, "--study", "killed"]
    benchmark_main(["run", *GRID, *where, *FAST_HEARTBEAT, "--out", str(tmp_path / "queued")])
    command = [sys.executable, "-m", "sb3_softconstraint.tools.benchmark", "worker", *where, *FAST_HEARTBEAT]
    env = {**os.environ, STANDIN_ENV: "3"}
    # own sessions: killing a worker's process group kills its training subprocess too, as a machine's death does
    with contextlib.ExitStack() as logs:
        workers = {
            name: subprocess.Popen(
                [*command, "--out", str(tmp_path / name)],
                env=env,
                start_new_session=True,
                stdout=logs.enter_context((tmp_path / f"{name}.log").open("w")),
                stderr=subprocess.STDOUT,
            )
            for name in ("a", "b")
        }
        try:
            killed = wait_for(
                lambda: _training_on(postgres_url, "killed", workers["a"].pid), 90, "worker a's progress", poll=0.2
            )
            capsys.readouterr()
            benchmark_main(["status", *where])
            assert f"running {killed.user_attrs['run_id']} on " in capsys.readouterr().out  # with its steps / 1,000
            os.killpg(workers["a"].pid, signal.SIGKILL)
            assert workers["b"].wait(timeout=150) == 0, (tmp_path / "b.log").read_text()
        finally:
            for process in workers.values():
                if process.poll() is None:
                    os.killpg(process.pid, signal.SIGKILL)
                process.wait()

    trials = grid_trials(postgres_url, "killed")
    finished = completed_by_run(trials)
    assert len(finished) == 6 and all(len(copies) == 1 for copies in finished.values())  # each run exactly once
    assert {trial.state for trial in trials} == {TrialState.COMPLETE, TrialState.FAIL}
    (stale,) = [trial for trial in trials if trial.state == TrialState.FAIL]
    assert stale.number == killed.number
    (retry,) = finished[killed.user_attrs["run_id"]]
    assert retry.system_attrs["failed_trial"] == killed.number
    assert all(trial.user_attrs["worker"].endswith(f":{workers['b'].pid}") for (trial,) in finished.values())
    assert retry.user_attrs["versions"]["numpy"] and retry.value == retry.user_attrs["final_mean"]
    capsys.readouterr()
    benchmark_main(["status", *where])
    assert "6 runs: 6 done, 0 running, 0 waiting, 0 failed (1 attempt of a dead worker retried)" in capsys.readouterr().out

    # the report from the database against the same grid on one machine (the default: grid.db in --out)
    benchmark_main(["report", *where, "--out", str(tmp_path / "report")])
    monkeypatch.setenv(STANDIN_ENV, "0.3")
    one = tmp_path / "one_machine"
    benchmark_main(["run", *GRID, "--out", str(one), "--workers", "2"])
    benchmark_main(["report", "--out", str(one)])
    many = tmp_path / "report"
    for name in ("seeds.md", "iqm.md", "iqm.json", f"curves_{IDP}.png"):
        assert (many / name).read_bytes() == (one / name).read_bytes(), name
    # steps/s and wall time are the machines' own; everything else is equal
    table = [line.rsplit(" | ", 1)[0] for line in (many / "table.md").read_text().splitlines()]
    assert table == [line.rsplit(" | ", 1)[0] for line in (one / "table.md").read_text().splitlines()]

    def rows(folder):
        return [{k: v for k, v in row.items() if k not in ("steps_per_s", "train_wall_s")}
                for row in csv.DictReader((folder / "runs.csv").open())]  # fmt: skip

    assert rows(many) == rows(one) and len(rows(one)) == 6
    # and the single machine's report read back from its database is its `report --out`, byte for byte
    benchmark_main(["report", "--storage", f"sqlite:///{one / 'grid.db'}", "--out", str(tmp_path / "one_db")])
    for name in REPORT_FILES:
        assert (tmp_path / "one_db" / name).read_bytes() == (one / name).read_bytes(), name
