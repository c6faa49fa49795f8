"""Where a grid stands: done / running / waiting / failed runs, each running run's progress, an estimated finish.

    sb3-softcon benchmark status --storage postgresql+psycopg2://user@db-host/benchmark --study table1
    sb3-softcon benchmark status --out results/pilot        # the single-machine grid in results/pilot/grid.db

A running run's progress is read from its logs (``train.log``'s last ``total_timesteps``, else the monitor files):
directly where its folder is on this machine, else as its worker last copied it into the trial with the heartbeat.
The estimate divides the steps left (queued budgets and the running runs' remainders) by the running runs' combined
measured steps/s; final evaluations are not in it. A running run whose heartbeat is older than the grace period is
shown as stale: its worker is gone, its whole budget counts as left and its speed does not count.
"""

import argparse
from pathlib import Path
from typing import Any

from optuna.trial import TrialState

from sb3_softconstraint.tools.benchmark.execution import training_progress
from sb3_softconstraint.tools.benchmark.grid import LOCAL_DATABASE, Grid, RunState, run_spec, storage_url


def run_progress(state: RunState) -> tuple[int, float | None]:
    """(steps done, steps/s) of a running run: from its logs if its folder is here, else from its trial."""
    attrs = state.trial.user_attrs
    folder = Path(attrs["folder"]) if "folder" in attrs else None
    if folder is not None and folder.is_dir():
        progress = training_progress(folder, run_spec(state.trial))
        if progress is not None:
            steps, elapsed = progress
            return steps, steps / elapsed if elapsed else None
    reported = attrs.get("progress") or {}
    return int(reported.get("steps", 0)), reported.get("steps_per_s")


def _duration(seconds: float) -> str:
    minutes = int(round(seconds / 60))
    return f"{minutes // 60}h {minutes % 60:02d}m" if minutes >= 60 else f"{minutes}m"


def summary(grid: Grid) -> dict[str, Any]:
    """Counts per state, the running runs' progress, the failed runs' errors and the estimated time left."""
    states = grid.run_states()
    by_state: dict[str, list[RunState]] = {"done": [], "running": [], "waiting": [], "failed": []}
    names = {TrialState.COMPLETE: "done", TrialState.RUNNING: "running", TrialState.WAITING: "waiting"}
    for state in sorted(states.values(), key=lambda state: state.run_id):
        by_state[names.get(state.state, "failed")].append(state)
    running = []
    stale = grid.stale_trial_ids()
    for state in by_state["running"]:
        steps, speed = run_progress(state)
        budget = int(state.trial.user_attrs["budget"])
        running.append({"run_id": state.run_id, "worker": state.trial.user_attrs.get("worker", "?"), "steps": steps,
                        "budget": budget, "steps_per_s": speed, "stale": state.trial._trial_id in stale})  # fmt: skip
    left = sum(int(state.trial.user_attrs["budget"]) for state in by_state["waiting"])
    # a dead worker's run trains again from the start, and its speed is no longer being made
    left += sum(entry["budget"] if entry["stale"] else max(entry["budget"] - entry["steps"], 0) for entry in running)
    speed = sum(entry["steps_per_s"] or 0.0 for entry in running if not entry["stale"])
    done_speeds = [state.trial.user_attrs.get("steps_per_s") for state in by_state["done"]]
    done_speeds = [value for value in done_speeds if value]
    return {
        "counts": {name: len(entries) for name, entries in by_state.items()},
        "retried_attempts": sum(state.failed_attempts for state in states.values() if state.state != TrialState.FAIL),
        "running": running,
        "failed": [{"run_id": s.run_id, "error": s.trial.user_attrs.get("error", "")} for s in by_state["failed"]],
        "steps_left": left,
        "steps_per_s": speed,
        "finished_run_steps_per_s": sum(done_speeds) / len(done_speeds) if done_speeds else None,
        "eta_s": left / speed if speed and left else None,
    }


def format_summary(result: dict[str, Any], where: str) -> str:
    counts = result["counts"]
    retried = result["retried_attempts"]
    plural = "s of dead workers" if retried > 1 else " of a dead worker"
    retried = f" ({retried} attempt{plural} retried)" if retried else ""
    lines = [f"{where}: {sum(counts.values())} runs: {counts['done']} done, {counts['running']} running, "
             f"{counts['waiting']} waiting, {counts['failed']} failed{retried}"]  # fmt: skip
    for entry in result["running"]:
        if entry["stale"]:
            lines.append(f"  stale {entry['run_id']} on {entry['worker']}: no heartbeat within the grace period, so its "
                         f"worker is gone (last seen at {entry['steps']:,} / {entry['budget']:,} steps); the next "
                         "worker to claim a run queues it again, to train from the start")  # fmt: skip
            continue
        speed = f"{entry['steps_per_s']:.0f} steps/s" if entry["steps_per_s"] else "speed not measured yet"
        share = entry["steps"] / entry["budget"] if entry["budget"] else 0.0
        eta = f", {_duration((entry['budget'] - entry['steps']) / entry['steps_per_s'])} left" if entry["steps_per_s"] else ""
        lines.append(f"  running {entry['run_id']} on {entry['worker']}: {entry['steps']:,} / {entry['budget']:,} steps "
                     f"({share:.0%}), {speed}{eta}")  # fmt: skip
    for entry in result["failed"]:
        first_line = entry["error"].splitlines()[0] if entry["error"] else "(no error recorded)"
        lines.append(f"  failed {entry['run_id']}: {first_line}")
    if result["eta_s"] is not None:
        lines.append(f"estimated finish in {_duration(result['eta_s'])}: {result['steps_left']:,} steps left at "
                     f"{result['steps_per_s']:.0f} steps/s (the running runs' measured speed; "
                     "final evaluations not included)")  # fmt: skip
    elif result["steps_left"] and result["finished_run_steps_per_s"]:
        single = result["steps_left"] / result["finished_run_steps_per_s"]
        lines.append(f"no speed measured now; {result['steps_left']:,} steps left take {_duration(single)} on one worker "
                     f"at the finished runs' {result['finished_run_steps_per_s']:.0f} steps/s")  # fmt: skip
    if counts["failed"]:
        lines.append("queue the failed runs again: benchmark run <the grid's options> --retry-failed")
    return "\n".join(lines)


def status(args: argparse.Namespace) -> None:
    if not args.storage and not (Path(args.out) / LOCAL_DATABASE).exists():
        raise SystemExit(f"no grid in {args.out}: no {LOCAL_DATABASE} there (benchmark run --out {args.out} makes one)")
    grid = Grid(storage_url(args), args.study)
    print(format_summary(summary(grid), f"study {args.study!r}" if args.storage else args.out))
