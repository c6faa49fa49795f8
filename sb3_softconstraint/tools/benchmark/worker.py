"""A worker of a benchmark grid: claims queued runs from the study, trains and evaluates each, records the result.

    # on every machine, as many as it has cores to spare (each run is one process on one core)
    sb3-softcon benchmark worker --storage postgresql+psycopg2://user@db-host/benchmark --study table1 --out runs_here

A worker claims one WAITING run at a time (:meth:`Grid.claim`), trains it into ``<out>/runs/<run id>/`` with
:func:`~sb3_softconstraint.tools.benchmark.execution.execute`, and stores the run's record (final metrics, package
versions) and the folder as the trial's attributes. While a run trains, a thread beats the trial's heartbeat and copies
the run's progress from its logs into the trial (``benchmark status`` reads it from any machine). It stops when nothing
is waiting and nothing is running; a running run could still come back to the queue if its worker dies, so by default
it waits for those (``--no-wait`` leaves them to others), or once ``--max-runs`` / ``--until`` say so.

* **A run another process holds** (the same ``--out`` shared with another worker or ``benchmark run``): the worker
  keeps its trial RUNNING with its heartbeat and waits for the lock; then it reads the record the other process wrote,
  or trains the run itself if there is none.
* **SIGTERM / SIGINT**: the worker forwards the signal to its training processes, waits for them, puts their runs back
  in the queue (WAITING, at their place) and exits with 128 + the signal's number. A run already in its final
  evaluation finishes it and is recorded.
* **SIGKILL** (or the machine's death): the training processes die with the worker (Linux); its runs' heartbeats stop,
  and the next worker to claim queues them again after the grace period.
* **The database out of reach**: every database call of the worker is retried with a growing pause (up to 30 s) for
  :data:`DATABASE_PATIENCE_S`; a run in training goes on meanwhile. A finished run whose record cannot be stored keeps
  it in its ``final_eval.json``, and whoever takes the run up again stores that record.
"""

from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import optuna
import sqlalchemy.exc
from optuna.trial import FrozenTrial, TrialState

from sb3_softconstraint.tools.benchmark.execution import (
    RunInProgress,
    Stopped,
    TrainingProcesses,
    execute,
    finished_record,
    training_progress,
)
from sb3_softconstraint.tools.benchmark.grid import Grid, run_spec
from sb3_softconstraint.tools.benchmark.spec import RunSpec, final_eval_path

#: seconds a worker keeps retrying a database call that fails (a restart of the database, a cut network) before it stops
DATABASE_PATIENCE_S = 15 * 60
#: what a database call that may succeed when tried again raises (Optuna wraps SQLAlchemy's errors in the first)
TRANSIENT_ERRORS = (optuna.exceptions.StorageInternalError, sqlalchemy.exc.SQLAlchemyError)

_Result = TypeVar("_Result")


def patiently(what: str, action: Callable[[], _Result]) -> _Result:
    """``action()``, tried again after a transient database error with a pause doubling from 0.5 s to 30 s, for at most
    :data:`DATABASE_PATIENCE_S`; each failure is logged to stderr.

    :param what: what the action does, for the log
    :param action: the database call
    """
    delay, deadline = 0.5, time.monotonic() + DATABASE_PATIENCE_S
    while True:
        try:
            return action()
        except TRANSIENT_ERRORS as error:
            if time.monotonic() + delay > deadline:
                raise
            print(f"database error while {what}, trying again in {delay:g} s: {error!r}", file=sys.stderr, flush=True)
            time.sleep(delay)
            delay = min(2 * delay, 30.0)


class StartWindow:
    """How many runs one invocation may still start (``--max-runs``) and until when (``--no-start-after``).

    Only starting is limited: a run that has begun always trains to its end, so an invocation given a time window
    ends with every run it started finished and no folder left half written.

    :param max_runs: runs this invocation may start; None: no limit
    :param minutes: minutes after which it starts none; None: no limit
    :param minutes_option: the option that gave ``minutes``, for the message
    """

    def __init__(self, max_runs: int | None, minutes: float | None, minutes_option: str = "--no-start-after") -> None:
        self.max_runs, self.minutes, self.minutes_option = max_runs, minutes, minutes_option
        self.started, self.begin = 0, time.monotonic()
        self.reason = ""
        self._lock = threading.Lock()

    def claim(self) -> bool:
        with self._lock:
            if self.max_runs is not None and self.started >= self.max_runs:
                self.reason = f"--max-runs {self.max_runs} reached"
                return False
            if self.minutes is not None and time.monotonic() - self.begin >= 60 * self.minutes:
                self.reason = f"{self.minutes_option} {self.minutes:g} minutes passed"
                return False
            self.started += 1
            return True

    def release(self) -> None:
        """Give back a claim whose run turned out to belong to another invocation."""
        with self._lock:
            self.started -= 1


class _RunWatch(threading.Thread):
    """Beats the trial's heartbeat and reports the run's progress (steps, steps/s from its logs) while it trains; with a
    terminal on stdout, also a progress bar."""

    def __init__(self, grid: Grid, trial: FrozenTrial, folder: Path, position: int) -> None:
        super().__init__(daemon=True)
        self.grid, self.trial, self.folder = grid, trial, folder
        self.spec = run_spec(trial)
        self.interval = float(grid.storage.get_heartbeat_interval() or 20)
        self.position = position
        self.done = threading.Event()

    def __enter__(self) -> _RunWatch:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.done.set()
        self.join()

    def run(self) -> None:
        from tqdm import tqdm

        bar = tqdm(total=self.spec.budget, desc=self.spec.run_id, unit="step", position=self.position, leave=False,
                   dynamic_ncols=True, disable=not sys.stdout.isatty())  # fmt: skip
        last_beat, unreadable = 0.0, False
        try:
            while True:
                try:
                    progress = training_progress(self.folder, self.spec)
                except Exception as error:  # an unreadable log must not stop the heartbeat, or the run is retried
                    if not unreadable:
                        print(f"progress of {self.spec.run_id} unreadable: {error!r}", file=sys.stderr, flush=True)
                    progress, unreadable = None, True
                if progress is not None:
                    bar.update(min(progress[0], self.spec.budget) - bar.n)
                if time.monotonic() - last_beat >= self.interval:
                    last_beat = time.monotonic()
                    self._beat(progress)
                if self.done.wait(1.0):
                    return
        finally:
            bar.close()

    def _beat(self, progress: tuple[int, float] | None) -> None:
        try:
            self.grid.heartbeat(self.trial)
            if progress is not None:
                steps, elapsed = progress
                self.grid.set(self.trial, "progress", {"steps": steps, "steps_per_s": steps / elapsed if elapsed else None})
        except Exception as error:  # the database out of reach for a moment: the next beat tries again
            print(f"heartbeat of {self.spec.run_id} failed: {error}", file=sys.stderr, flush=True)


def _error_text(error: Exception, folder: Path) -> str:
    """The error and the end of the run's ``train.log``: enough to see why without the worker's machine."""
    text = f"{type(error).__name__}: {error}"
    log = folder / "train.log"
    if log.exists():
        tail = log.read_text(errors="replace").splitlines()[-20:]
        text += "\n--- end of train.log ---\n" + "\n".join(tail)
    return text


def _execute_when_free(spec: RunSpec, out: Path, protocol: dict[str, int], window: StartWindow,
                       processes: TrainingProcesses) -> dict[str, Any]:  # fmt: skip
    """:func:`execute`, waiting while another process holds the run (then its record is read back, or the run trained
    here if it has none); the start is given back to ``window``, as that process trains it."""
    waiting = False
    while True:
        try:
            return execute(spec, out, protocol["eval_freq"], protocol["eval_episodes"], protocol["final_episodes"],
                           processes)  # fmt: skip
        except RunInProgress as busy:
            if not waiting:
                window.release()
                print(f"waiting: {busy}", flush=True)
                waiting = True
        if processes.stopped.wait(2.0):
            raise Stopped(f"the worker stopped while waiting for {spec.run_id}")


def run_trial(grid: Grid, trial: FrozenTrial, out: Path, window: StartWindow, processes: TrainingProcesses,
              position: int = 0) -> None:  # fmt: skip
    """Train and evaluate one claimed run and finish its trial: COMPLETE with the record, FAIL with the error, or
    WAITING again when the worker is stopped."""
    spec = run_spec(trial)
    marker = final_eval_path(out, spec)
    if finished_record(marker) is not None:  # finished before (e.g. by an invocation before the grid had a database)
        window.release()  # read back, not counted
    patiently("recording the run's folder", lambda: grid.set(trial, "folder", str(marker.parent.resolve())))
    try:
        with _RunWatch(grid, trial, marker.parent, position):
            record = _execute_when_free(spec, out, trial.user_attrs["protocol"], window, processes)
    except Stopped:
        patiently("putting a run back in the queue", lambda: grid.hand_back(trial))
        print(f"stopped {spec.run_id}: back in the queue", flush=True)
        return
    except Exception as error:  # one failed run must not stop the others
        text = _error_text(error, marker.parent)
        patiently("recording a failed run", lambda: grid.fail(trial, text))
        print(f"FAILED {spec.run_id}: {error}", flush=True)
        return
    if patiently("storing a run's record", lambda: grid.complete(trial, record)):
        print(f"done {spec.run_id}: {record['final_mean']:.1f} +- {record['final_std']:.1f}", flush=True)
    else:
        print(f"{spec.run_id}: finished; another trial of this run holds or will hold its record", flush=True)


def _work_loop(grid: Grid, out: Path, window: StartWindow, claiming: threading.Lock, wait: bool, position: int,
               processes: TrainingProcesses) -> None:  # fmt: skip
    poll = min(float(grid.storage.get_heartbeat_interval() or 20), 5.0)

    def claim() -> FrozenTrial | None:
        grid.retry_stale()
        return grid.claim()

    while not processes.stopped.is_set():
        if not window.claim():
            print(f"worker stops: {window.reason}", flush=True)
            return
        with claiming:  # the database serialises claims between processes; this, between this process's threads
            trial = patiently("claiming a run", claim)
        if trial is None:
            window.release()
            if wait and patiently("looking for running runs", lambda: grid.trials((TrialState.RUNNING,))):
                processes.stopped.wait(poll)  # a running run comes back to the queue if its worker's heartbeat stops
                continue
            return
        run_trial(grid, trial, out, window, processes, position)


@contextlib.contextmanager
def _forwarding_signals(processes: TrainingProcesses) -> Iterator[None]:
    """SIGTERM and SIGINT stop the training processes (:meth:`TrainingProcesses.stop`) instead of this process at once;
    only the main thread can install handlers, elsewhere signals stay as they are."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def forward(signum: int, frame: Any) -> None:
        print(f"worker: {signal.Signals(signum).name}, stopping the training processes; their runs go back to the queue",
              file=sys.stderr, flush=True)  # fmt: skip
        processes.stop(signum)

    previous = {signum: signal.signal(signum, forward) for signum in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def work(grid: Grid, out: Path, n_workers: int, window: StartWindow, wait: bool = True) -> None:
    """Work the grid off with ``n_workers`` runs at a time in this process (threads waiting on one process each).

    :param grid: the grid's study
    :param out: where the run folders go
    :param n_workers: runs at a time
    :param window: how many runs it may start, until when
    :param wait: go on while runs are RUNNING elsewhere (they come back if their worker dies)
    :raises SystemExit: with 128 + the signal's number after SIGTERM or SIGINT stopped it
    """
    processes = TrainingProcesses()
    claiming = threading.Lock()
    threads = [threading.Thread(target=_work_loop, args=(grid, out, window, claiming, wait, position, processes))
               for position in range(n_workers)]  # fmt: skip
    with _forwarding_signals(processes):
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    if processes.signal is not None:
        raise SystemExit(128 + processes.signal)


def worker(args: argparse.Namespace) -> None:
    if args.max_runs is not None and args.max_runs < 0:
        raise ValueError(f"--max-runs {args.max_runs}: give 0 or more runs")
    grid = Grid(args.storage, args.study, heartbeat_interval=args.heartbeat_interval, grace_period=args.grace_period,
                max_retry=args.max_retry)  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    work(grid, out, args.workers, StartWindow(args.max_runs, args.until, "--until"), wait=not args.no_wait)
