"""The benchmark grid under faults: racing claims, killed and stopped workers, lost heartbeats, cut-short markers.

Real processes, real signals and real databases (SQLite and conftest.py's PostgreSQL server); the runs are the
harness's stand-in (``SB3_SOFTCON_BENCHMARK_STANDIN``), so a run takes a second and two executions of one grid give
the same numbers.
"""

import csv
import json
import multiprocessing
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
from helpers import wait_for
from optuna.storages._rdb import models
from optuna.trial import TrialState
from sqlalchemy import orm

from sb3_softconstraint.tools.benchmark import execution
from sb3_softconstraint.tools.benchmark import main as benchmark_main
from sb3_softconstraint.tools.benchmark.execution import STANDIN_ENV, execute
from sb3_softconstraint.tools.benchmark.grid import Grid
from sb3_softconstraint.tools.benchmark.spec import RunSpec, final_eval_path

IDP = "InvertedDoublePendulum-v5"
PROTOCOL = {"eval_freq": 100, "eval_episodes": 1, "final_episodes": 1}
#: thirty runs: three methods x ten seeds, 1000 steps, an evaluation every 100
GRID = ["--algos", "softcon", "ppo", "pofd", "--envs", IDP, "--seeds", *map(str, range(10)), "--budget", "1000",
        "--eval-freq", "100"]  # fmt: skip
#: a dead worker's run is queued again 2 s after its last heartbeat
FAST_HEARTBEAT = ["--heartbeat-interval", "1", "--grace-period", "2"]
WORKER = [sys.executable, "-m", "sb3_softconstraint.tools.benchmark", "worker"]


@pytest.fixture(params=["sqlite", "postgresql"])
def storage(request, tmp_path) -> str:
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'grid.db'}"
    return request.getfixturevalue("postgres_url")


def standin_processes(out: Path) -> list[int]:
    """Live stand-in training processes of run folders under ``out`` (any parent), from /proc."""
    found = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            arguments = (entry / "cmdline").read_bytes().split(b"\0")
        except OSError:  # gone meanwhile
            continue
        if any(argument.endswith(b"standin.py") for argument in arguments) and any(
            argument.startswith(str(out).encode()) for argument in arguments
        ):
            found.append(int(entry.name))
    return found


def specs(n: int) -> list[RunSpec]:
    return [RunSpec("ppo", IDP, seed, 1000) for seed in range(n)]


# ---------------------------------------------------------------------------- claims
def _claim_until_empty(url: str, study: str, barrier, results) -> None:
    grid = Grid(url, study)
    barrier.wait()
    numbers = []
    while (trial := grid.claim()) is not None:
        numbers.append(trial.number)
    results.put(numbers)


def test_processes_claiming_at_once_each_get_their_own_trials(storage):
    study = f"claims_{os.getpid()}_{time.monotonic_ns()}"
    grid = Grid(storage, study, create=True)
    grid.enqueue(specs(200), PROTOCOL)
    context = multiprocessing.get_context("spawn")
    barrier, results = context.Barrier(4), context.Queue()
    claimers = [context.Process(target=_claim_until_empty, args=(storage, study, barrier, results)) for _ in range(4)]
    for claimer in claimers:
        claimer.start()
    claimed = [results.get(timeout=240) for _ in claimers]
    for claimer in claimers:
        claimer.join(timeout=30)
        assert claimer.exitcode == 0
    assert sorted(number for numbers in claimed for number in numbers) == list(range(200))  # every trial exactly once
    assert sum(1 for numbers in claimed if numbers) >= 2  # they did race
    trials = grid.trials()
    assert {trial.state for trial in trials} == {TrialState.RUNNING}
    with orm.Session(grid.storage.engine) as session:  # each claim wrote its heartbeat with it
        beating = {beat.trial_id for beat in session.query(models.TrialHeartbeatModel)}
    assert beating == {trial._trial_id for trial in trials}


# ---------------------------------------------------------------------------- a finished run is never lost
def test_a_run_finished_by_another_process_completes_the_trial_waiting_for_it(tmp_path, monkeypatch):
    monkeypatch.setenv(STANDIN_ENV, "0.2")
    out, url = tmp_path / "out", f"sqlite:///{tmp_path / 'grid.db'}"
    (spec,) = specs(1)
    grid = Grid(url, create=True)
    grid.enqueue([spec], PROTOCOL)
    marker = final_eval_path(out, spec)
    record = {"run_id": spec.run_id, "algo": "ppo", "final_mean": 7.0, "final_std": 1.0}
    lock = out / "runs" / f"{spec.run_id}.lock"
    lock.parent.mkdir(parents=True)
    # another process on the same --out holds the run, then finishes it
    holder = subprocess.Popen(
        [sys.executable, "-c", f"import fcntl, pathlib, time; f = open({str(lock)!r}, 'a'); fcntl.flock(f, fcntl.LOCK_EX); "
         f"print('held', flush=True); time.sleep(3); p = pathlib.Path({str(marker)!r}); p.parent.mkdir(exist_ok=True); "
         f"p.write_text({json.dumps(record)!r})"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        benchmark_main(["worker", "--storage", url, "--out", str(out), "--no-wait", "--heartbeat-interval", "1"])
    finally:
        holder.kill()
        holder.wait()
    (trial,) = grid.trials()
    assert trial.state == TrialState.COMPLETE and trial.value == 7.0 and "error" not in trial.user_attrs
    assert [{key: entry[key] for key in record} for entry in grid.records()] == [record]


def test_a_record_finished_after_its_trial_was_taken_reaches_the_study_once(tmp_path):
    grid = Grid(f"sqlite:///{tmp_path / 'grid.db'}", create=True, heartbeat_interval=1, grace_period=1)
    grid.enqueue(specs(1), PROTOCOL)
    slow = grid.claim()
    time.sleep(2.5)  # its heartbeat went stale: failed and queued again
    grid.retry_stale()
    assert [trial.state for trial in grid.trials()] == [TrialState.FAIL, TrialState.WAITING]
    record = {"run_id": slow.user_attrs["run_id"], "final_mean": 5.0, "final_std": 0.5}
    assert grid.complete(slow, record)  # onto the waiting retry
    assert [trial.state for trial in grid.trials()] == [TrialState.FAIL, TrialState.COMPLETE]
    assert not grid.complete(slow, record)  # twice: still one record
    assert [trial.state for trial in grid.trials()] == [TrialState.FAIL, TrialState.COMPLETE]
    assert [entry["final_mean"] for entry in grid.records()] == [5.0] and grid.trials()[1].value == 5.0


def test_a_run_left_failed_between_a_stale_trial_and_its_retry_is_queued_again(tmp_path):
    """A worker SIGKILLed after failing a stale trial and before queuing its retry: the next sweep queues it."""
    grid = Grid(f"sqlite:///{tmp_path / 'grid.db'}", create=True, heartbeat_interval=1, grace_period=1)
    grid.enqueue(specs(2), PROTOCOL)
    stranded, broken = grid.claim(), grid.claim()
    assert grid._finish(stranded._trial_id, TrialState.FAIL)  # failed as stale; the retry never queued
    grid.fail(broken, "RuntimeError: the run failed")  # a run that failed on its own stays failed
    grid.retry_stale()
    states = grid.run_states()
    assert states[stranded.user_attrs["run_id"]].state == TrialState.WAITING
    assert states[broken.user_attrs["run_id"]].state == TrialState.FAIL
    grid.retry_stale()  # nothing more: one retry
    assert [trial.state for trial in grid.trials()].count(TrialState.WAITING) == 1
    assert grid.claim().user_attrs["run_id"] == stranded.user_attrs["run_id"]


def test_a_cut_short_final_eval_json_is_a_run_to_train_again(tmp_path, monkeypatch):
    spec = RunSpec("ppo", "Hopper-v5", 1, 1000)
    marker = final_eval_path(tmp_path, spec)
    marker.parent.mkdir(parents=True)
    marker.write_text('{"run_id": "ppo__Hopper-v5__default__s1__1000", "final_me')  # the disk filled up

    class Done:
        returncode = 0

    monkeypatch.setattr(execution, "run_child", lambda command, **kwargs: Done())
    monkeypatch.setattr(execution, "final_evaluation", lambda *a: {"mean": 3.0, "std": 1.0, "returns": [2.0, 4.0]})
    record = execute(spec, tmp_path, 500, 1, 2)
    assert record["final_mean"] == 3.0 and json.loads(marker.read_text()) == record
    assert [path.name for path in marker.parent.iterdir() if path.name.endswith(".tmp")] == []


def test_a_running_trial_without_a_heartbeat_is_queued_again(tmp_path):
    """A worker killed between marking its trial RUNNING and its first heartbeat must not leave the run stuck."""
    out, url = tmp_path / "out", f"sqlite:///{tmp_path / 'grid.db'}"
    grid = Grid(url, create=True)
    grid.enqueue(specs(1), PROTOCOL)
    (trial,) = grid.trials()
    grid.storage.set_trial_state_values(trial._trial_id, TrialState.RUNNING)  # no heartbeat written
    worker = subprocess.run([*WORKER, "--storage", url, "--out", str(out), "--heartbeat-interval", "1",
                             "--grace-period", "1"], env={**os.environ, STANDIN_ENV: "0.2"},
                            capture_output=True, text=True, timeout=60)  # fmt: skip
    assert worker.returncode == 0, worker.stdout + worker.stderr
    assert [trial.state for trial in grid.trials()] == [TrialState.FAIL, TrialState.COMPLETE]


def test_a_worker_goes_on_after_a_database_error_in_its_claim(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv(STANDIN_ENV, "0.1")
    out, url = tmp_path / "out", f"sqlite:///{tmp_path / 'grid.db'}"
    grid = Grid(url, create=True)
    grid.enqueue(specs(2), PROTOCOL)
    claim, failures = Grid.claim, [optuna.exceptions.StorageInternalError("database is locked")]

    def flaky_claim(self):
        if failures:
            raise failures.pop()
        return claim(self)

    monkeypatch.setattr(Grid, "claim", flaky_claim)
    benchmark_main(["worker", "--storage", url, "--out", str(out), "--no-wait"])
    assert [trial.state for trial in grid.trials()] == [TrialState.COMPLETE] * 2
    assert "database error while claiming a run" in capsys.readouterr().err


# ---------------------------------------------------------------------------- signals
def test_a_stopped_or_killed_worker_leaves_no_training_process_behind(tmp_path):
    out, url = tmp_path / "out", f"sqlite:///{tmp_path / 'grid.db'}"
    grid = Grid(url, create=True)
    grid.enqueue(specs(1), PROTOCOL)
    command = [*WORKER, "--storage", url, "--out", str(out), "--heartbeat-interval", "1"]
    env = {**os.environ, STANDIN_ENV: "60"}

    # SIGTERM to the worker alone (not its process group): it stops its training process and hands the run back
    worker = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        wait_for(lambda: standin_processes(out), 60, "the stand-in run to start")
        worker.send_signal(signal.SIGTERM)
        assert worker.wait(timeout=30) == 128 + signal.SIGTERM, worker.stderr.read()
        assert standin_processes(out) == []  # reaped before the worker exited
        (trial,) = grid.trials()
        assert trial.state == TrialState.WAITING  # back in the queue at its place

        # SIGKILL: nothing in the worker runs, the kernel kills the training process with it
        worker = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        (training,) = wait_for(lambda: standin_processes(out), 60, "the stand-in run to start again")
        worker.kill()
        worker.wait(timeout=30)
        wait_for(lambda: not standin_processes(out), 10, f"the orphaned training process {training} to die")
        assert [trial.state for trial in grid.trials()] == [TrialState.RUNNING]  # to go stale, then retried
    finally:
        if worker.poll() is None:
            worker.kill()
            worker.wait()
        for pid in standin_processes(out):
            os.kill(pid, signal.SIGKILL)


# ---------------------------------------------------------------------------- the soak
def _report(tmp_path: Path, name: str, where: list[str]) -> Path:
    folder = tmp_path / name
    benchmark_main(["report", *where, "--out", str(folder)])
    return folder


def _rows(folder: Path) -> list[dict[str, str]]:
    return [{key: value for key, value in row.items() if key not in ("steps_per_s", "train_wall_s")}
            for row in csv.DictReader((folder / "runs.csv").open())]  # fmt: skip


@pytest.fixture(scope="module")
def one_worker_report(tmp_path_factory) -> Path:
    """The soak's grid run by one worker that nothing disturbs, and its report."""
    out = tmp_path_factory.mktemp("one_worker")
    with pytest.MonkeyPatch.context() as monkeypatch:
        monkeypatch.setenv(STANDIN_ENV, "0.1")
        benchmark_main(["run", *GRID, "--out", str(out), "--workers", "1"])
    benchmark_main(["report", "--out", str(out)])
    return out


@pytest.mark.slow
def test_workers_killed_and_stopped_at_random_lose_and_duplicate_nothing(storage, tmp_path, one_worker_report):
    study = f"soak_{time.monotonic_ns()}"
    out, where = tmp_path / "out", ["--storage", storage, "--study", study]
    benchmark_main(["run", *GRID, *where, *FAST_HEARTBEAT, "--out", str(out), "--workers", "0"])
    command = [*WORKER, *where, *FAST_HEARTBEAT, "--max-retry", "1000", "--out", str(out)]
    env = {**os.environ, STANDIN_ENV: "1"}
    rng = random.Random(63)
    grid = Grid(storage, study)

    def start(index: int) -> subprocess.Popen:
        log = (tmp_path / f"worker{index}.log").open("a")
        return subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)

    def finished() -> int:
        return sum(state.state == TrialState.COMPLETE for state in grid.run_states().values())

    workers, faults = [start(index) for index in range(3)], []
    deadline = time.monotonic() + 150
    try:
        while any(worker.poll() is None for worker in workers):
            assert time.monotonic() < deadline, f"{finished()} of 30 runs done; faults {faults}"
            time.sleep(rng.uniform(2.0, 4.0))
            if len(faults) >= 8 or finished() >= 27:
                continue
            index, fault = rng.randrange(3), rng.choice([signal.SIGKILL, signal.SIGTERM])
            workers[index].send_signal(fault)
            workers[index].wait(timeout=60)
            faults.append((index, fault.name, workers[index].returncode))
            workers[index] = start(index)
    finally:
        for worker in workers:
            if worker.poll() is None:
                worker.kill()
                worker.wait()
    assert all(worker.returncode == 0 for worker in workers), faults
    assert len(faults) >= 4 and {name for _, name, _ in faults} == {"SIGKILL", "SIGTERM"}
    assert all(code in (-signal.SIGKILL, 128 + signal.SIGTERM, -signal.SIGTERM) for _, _, code in faults), faults

    trials = grid.trials()
    complete: dict[str, int] = {}
    for trial in trials:
        if trial.state == TrialState.COMPLETE:
            complete[trial.user_attrs["run_id"]] = complete.get(trial.user_attrs["run_id"], 0) + 1
    assert len(complete) == 30 and set(complete.values()) == {1}  # every run exactly once
    assert [trial.user_attrs["error"] for trial in trials if "error" in trial.user_attrs] == []  # none failed
    assert {state.state for state in grid.run_states().values()} == {TrialState.COMPLETE}
    assert standin_processes(out) == []  # no orphan

    many = _report(tmp_path, "report", where)
    for name in ("seeds.md", "iqm.md", "iqm.json", f"curves_{IDP}.png"):
        assert (many / name).read_bytes() == (one_worker_report / name).read_bytes(), name
    table = [line.rsplit(" | ", 1)[0] for line in (many / "table.md").read_text().splitlines()]
    assert table == [line.rsplit(" | ", 1)[0] for line in (one_worker_report / "table.md").read_text().splitlines()]
    assert _rows(many) == _rows(one_worker_report) and len(_rows(many)) == 30
