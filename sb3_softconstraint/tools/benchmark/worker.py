"""A worker of a benchmark grid: claims queued runs from the study, trains and evaluates each as ``benchmark run`` does.

    # on every machine, as many as it has cores to spare (each run is one process on one core)
    sb3-softcon benchmark worker --storage postgresql+psycopg2://user@db-host/benchmark --study table1 --out runs_here

A worker claims one WAITING run at a time (:meth:`Grid.claim`), trains it into ``<out>/runs/<run id>/`` with
:func:`~sb3_softconstraint.tools.benchmark.run.execute`, and stores the run's record (final metrics, package versions)
and the folder as the trial's attributes. While a run trains, a thread beats the trial's heartbeat and copies the run's
progress from its logs into the trial (``benchmark status`` reads it from any machine). It stops when nothing is
waiting and nothing is running; a running run could still come back to the queue if its worker dies, so by default
it waits for those (``--no-wait`` leaves them to others), or once ``--max-runs`` / ``--until`` say so.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path

from optuna.trial import FrozenTrial, TrialState

from sb3_softconstraint.tools.benchmark import run as runs
from sb3_softconstraint.tools.benchmark.grid import Grid, run_spec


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
                    progress = runs.training_progress(self.folder, self.spec)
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


def run_trial(grid: Grid, trial: FrozenTrial, out: Path, window: runs._StartWindow, position: int = 0) -> None:
    """Train and evaluate one claimed run and finish its trial: COMPLETE with the record, or FAIL with the error."""
    spec = run_spec(trial)
    marker = runs.final_eval_path(out, spec)
    if marker.exists():  # finished before (e.g. by an invocation before the grid had a database): read back, not counted
        window.release()
    grid.set(trial, "folder", str(marker.parent.resolve()))
    protocol = trial.user_attrs["protocol"]
    try:
        with _RunWatch(grid, trial, marker.parent, position):
            record = runs.execute(spec, out, protocol["eval_freq"], protocol["eval_episodes"], protocol["final_episodes"])
    except runs.RunInProgress as busy:  # a process outside this grid's database holds the folder
        window.release()
        grid.fail(trial, f"RunInProgress: {busy}")
        print(f"skipped: {busy}", flush=True)
        return
    except Exception as error:  # one failed run must not stop the others
        grid.fail(trial, _error_text(error, marker.parent))
        print(f"FAILED {spec.run_id}: {error}", flush=True)
        return
    if grid.complete(trial, record):
        print(f"done {spec.run_id}: {record['final_mean']:.1f} +- {record['final_std']:.1f}", flush=True)
    else:
        print(f"{spec.run_id}: finished after its trial was given to another worker; that attempt counts", flush=True)


def _work_loop(grid: Grid, out: Path, window: runs._StartWindow, claiming: threading.Lock, wait: bool, position: int) -> None:
    poll = min(float(grid.storage.get_heartbeat_interval() or 20), 5.0)
    while True:
        if not window.claim():
            print(f"worker stops: {window.reason}", flush=True)
            return
        with claiming:  # the database serialises claims between processes; this, between this process's threads
            grid.retry_stale()
            trial = grid.claim()
        if trial is None:
            window.release()
            if wait and grid.trials((TrialState.RUNNING,)):
                time.sleep(poll)  # a running run comes back to the queue if its worker's heartbeat stops
                continue
            return
        run_trial(grid, trial, out, window, position)


def work(grid: Grid, out: Path, n_workers: int, window: runs._StartWindow, wait: bool = True) -> None:
    """Work the grid off with ``n_workers`` runs at a time in this process (threads waiting on one process each)."""
    claiming = threading.Lock()
    threads = [threading.Thread(target=_work_loop, args=(grid, out, window, claiming, wait, position))
               for position in range(n_workers)]  # fmt: skip
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()


def worker(args: argparse.Namespace) -> None:
    if args.max_runs is not None and args.max_runs < 0:
        raise ValueError(f"--max-runs {args.max_runs}: give 0 or more runs")
    grid = Grid(args.storage, args.study, heartbeat_interval=args.heartbeat_interval, grace_period=args.grace_period,
                max_retry=args.max_retry)  # fmt: skip
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    work(grid, out, args.workers, runs._StartWindow(args.max_runs, args.until, "--until"), wait=not args.no_wait)
