"""A grid's finished runs as the report's tables read them: each run's record, folder, log and periodic
evaluations, and the statistics over runs (rliable's IQM and probability of improvement, the tables' rounding).

:mod:`~sb3_softconstraint.tools.benchmark.report` and :mod:`~sb3_softconstraint.tools.benchmark.ablations` both build
on it; it imports neither.
"""

import contextlib
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from sb3_softconstraint import shipped
from sb3_softconstraint.tools.benchmark.spec import RunSpec, zoo_run_folder


def load_records(out: Path) -> list[dict[str, Any]]:
    return [json.loads(path.read_text()) for path in sorted((out / "runs").glob("*/final_eval.json"))]


def random_returns() -> dict[str, float]:
    """Random-policy dense returns per task, from the committed calibration (``demos/calibration.json``)."""
    data = shipped.calibration()
    return {env: entry["random_policy"]["dense_mean"] for env, entry in data.items() if "random_policy" in entry}


def demo_returns() -> dict[str, float]:
    """Our shipped imperfect demo's return per task (from its manifest)."""
    result = {}
    for manifest in shipped.data_dir("demos").glob("*/manifest.json"):
        data = json.loads(manifest.read_text())
        value = data.get("imperfect", {}).get("mean_return")
        if value is not None:
            result[data.get("env", manifest.parent.name)] = float(value)
    return result


def normalised(value: Any, env: str, demos: dict[str, float], randoms: dict[str, float]) -> Any:
    """A return (or an array of them) as (R - random) / (demo - random); random is 0 where the calibration has no
    random policy for ``env``."""
    low = randoms.get(env, 0.0)
    return (value - low) / (demos[env] - low)


def rounded(value: float) -> str:
    """A return as the tables print it: one decimal below 100 in magnitude, none from there on."""
    return f"{value:.1f}" if abs(value) < 100 else f"{value:.0f}"


@contextlib.contextmanager
def _seeded_bootstrap() -> Iterator[None]:
    """numpy's global RNG seeded for rliable's bootstrap and restored after it, so that a report's intervals are the
    same on every rerun: rliable draws its resamples from ``np.random`` whatever random state it is given."""
    state = np.random.get_state()
    np.random.seed(0)
    try:
        yield
    finally:
        np.random.set_state(state)


def iqm_intervals(scores: dict[str, np.ndarray]) -> dict[str, tuple[float, float, float]]:
    """rliable's IQM and 95% stratified-bootstrap interval per method; ``scores[method]`` is (runs, tasks)."""
    from rliable import library as rly
    from rliable import metrics

    with _seeded_bootstrap():
        point, intervals = rly.get_interval_estimates(scores, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=2000)
    return {algo: (float(point[algo][0]), float(intervals[algo][0][0]), float(intervals[algo][1][0])) for algo in scores}


#: the method whose probability of improvement over every other method ``improvement.md`` reports
OURS = "softcon"


def improvement_interval(ours: np.ndarray, other: np.ndarray) -> tuple[float, float, float]:
    """rliable's probability of improvement P(ours > other) (the Mann-Whitney U statistic over all pairs of runs,
    ties counting half, averaged over tasks) and its 95% stratified independent-bootstrap interval; ``ours`` and
    ``other`` are (runs, tasks) with the tasks in the same order."""
    from rliable import library as rly
    from rliable import metrics

    with _seeded_bootstrap():
        point, intervals = rly.get_interval_estimates({"pair": [ours, other]}, metrics.probability_of_improvement, reps=2000)
    low, high = np.ravel(intervals["pair"])
    return float(point["pair"]), float(low), float(high)


def run_folder(run_id: str, out: Path, folders: dict[str, Path] | None) -> Path:
    """A run's folder: the one its worker recorded (``folders[run_id]``), else ``<out>/runs/<run id>``."""
    return (folders or {}).get(run_id, out / "runs" / run_id)


#: the logs a run folder may hold, SB3's CSV (what runs write from Phase A on) before the stdout log of older grids
RUN_LOGS = ("progress.csv", "train.log")


def run_log(record: dict[str, Any], out: Path, folders: dict[str, Path] | None) -> Path | None:
    """A run's log: ``progress.csv`` in its run folder, else its stdout log ``train.log``; None where it has neither."""
    folder = run_folder(record["run_id"], out, folders)
    return next((folder / name for name in RUN_LOGS if (folder / name).is_file()), None)


def update_summary(record: dict[str, Any], out: Path, folders: dict[str, Path] | None) -> dict[str, Any] | None:
    """What a run's updates did (``sb3-softcon diagnostics --summary`` of its log), or None where its folder
    holds no log or the log no update of ours."""
    from sb3_softconstraint.tools.diagnostics import summarise

    log = run_log(record, out, folders)
    summary = summarise(log) if log is not None else None
    return summary if summary and summary["updates"] else None


def evaluations_path(record: dict[str, Any], out: Path, folders: dict[str, Path] | None) -> tuple[RunSpec, Path]:
    """A run record's spec and where the zoo wrote its periodic evaluations (``evaluations.npz``) inside its run
    folder."""
    spec = RunSpec(record["algo"], record["env"], record["seed"], record["budget"], record["variant"])
    return spec, zoo_run_folder(run_folder(spec.run_id, out, folders), spec) / "evaluations.npz"
