"""How well the linearised constraint predicts MMD^2: b.x (and the reweighted estimate) against the next batch.

    sb3-softcon benchmark prediction --out results/table1_protocol                # every MMD method, every task
    sb3-softcon benchmark prediction --out results/softcon_variants_1m --algos softcon

Each update of an MMD method logs ``train/mmd2`` (this batch against the demos) and, where its line search
accepted a point, ``train/predicted_mmd2_change`` (the cost surrogate's change there, b.x to first order) and, with
``checked_constraint``, ``train/reweighted_mmd2_change``. The change that followed is the next update's MMD^2 minus
this one's (*realised*). Updates whose line search kept theta_k (nothing predicted) measure what the realised change
is without any step: the batch-to-batch noise of MMD^2 (and the drift of the VecNormalize statistics).

Per (algorithm, task, variant), pooled over seeds: the number of updates, the OLS slope of realised on predicted
(1 = calibrated; a 95% bootstrap interval over updates) and its intercept (the realised change where the estimate
is 0: a positive one is what every step adds beyond the estimate, e.g. the second-order term), their correlation,
the share of updates whose realised change has the predicted sign, mean predicted / mean realised, and the
standard deviation of the realised change after the updates that took no step. Written to ``prediction.md`` and
``prediction.json`` in ``--into`` (default ``--out``).

``prediction_split.md`` splits ours' updates by whether the constraint decided the step (bound) or not (free), and
regresses the realised change on b.x and on the violation c of each. In the free updates the step does not answer c,
so a slope of -k on c is regression to the mean: k is the share of c's variance that is the batch estimate's noise.
In the bound updates b.x is sized from c, so the two slopes there cannot be told apart; set beside the free
updates' they say how much of a bound step's apparent effect the noise of c alone would give.
"""

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_softconstraint.tools.benchmark.records import run_log
from sb3_softconstraint.tools.diagnostics import constraint_bound, read_updates

#: the estimates of a step's MMD^2 change that are compared with the realised one
ESTIMATES = {"predicted": "train/predicted_mmd2_change", "reweighted": "train/reweighted_mmd2_change"}
BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED = 2000, 0


def update_pairs(log: Path) -> dict[str, list[tuple[float, ...]]]:
    """(estimate, realised change) of each update followed by another, by estimate; ``"none"``: (0, realised) of the
    updates that took no step; ``"bound"`` and ``"free"``: (b.x, realised, violation c) of the updates that took a
    step and log the violation, split by whether the constraint decided the step
    (:func:`~sb3_softconstraint.tools.diagnostics.constraint_bound`)."""
    rows = [row for row in read_updates(log) if row.get("train/mmd2")]
    mmd2 = [float(row["train/mmd2"]) for row in rows]
    pairs: dict[str, list[tuple[float, ...]]] = {"none": [], "bound": [], "free": [], **{name: [] for name in ESTIMATES}}
    for row, now, after in zip(rows, mmd2, mmd2[1:], strict=False):
        realised = after - now
        if row.get("train/is_line_search_success") in ("0", "0.0") or not any(row.get(key) for key in ESTIMATES.values()):
            pairs["none"].append((0.0, realised))
        elif row.get("train/predicted_mmd2_change") and row.get("train/constraint_violation"):
            case = "bound" if constraint_bound(row) else "free"
            pairs[case].append((float(row["train/predicted_mmd2_change"]), realised, float(row["train/constraint_violation"])))
        for name, key in ESTIMATES.items():
            if row.get(key):
                pairs[name].append((float(row[key]), realised))
    return pairs


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    """The OLS slope of y on x (nan where x does not vary)."""
    spread = np.var(x)
    return float(np.cov(x, y, bias=True)[0, 1] / spread) if spread > 0 else float("nan")


def _slope_interval(x: np.ndarray, y: np.ndarray) -> list[float]:
    """A 95% bootstrap interval over the pairs of :func:`_slope`."""
    rng = np.random.default_rng(BOOTSTRAP_SEED)
    resampled = [_slope(x[index], y[index]) for index in rng.integers(0, len(x), (BOOTSTRAP_RESAMPLES, len(x)))]
    return [float(bound) for bound in np.nanpercentile(resampled, [2.5, 97.5])]


def violation_split(triples: list[tuple[float, ...]]) -> dict[str, Any]:
    """For (b.x, realised, c) triples: the slope of realised on b.x, and of realised on the violation c. Where the
    step does not answer c (the free updates), realised = -k c to first order measures regression to the mean: k is
    the share of c's variance that is the batch estimate's noise, which the next batch does not repeat."""
    if len(triples) < 3:
        return {"updates": len(triples)}
    predicted, realised, violation = np.array(triples).T
    return {
        "updates": len(triples),
        "slope": _slope(predicted, realised),
        "slope_95": _slope_interval(predicted, realised),
        "violation_slope": _slope(violation, realised),
        "violation_slope_95": _slope_interval(violation, realised),
    }


def calibration(pairs: list[tuple[float, float]]) -> dict[str, Any]:
    """Slope (OLS of realised on estimate, with a bootstrap interval), correlation, sign agreement, mean ratio."""
    if len(pairs) < 3:
        return {"updates": len(pairs)}
    estimate, realised = np.array(pairs).T
    agree = np.sign(estimate) == np.sign(realised)
    slope = _slope(estimate, realised)
    return {
        "updates": len(pairs),
        "slope": slope,
        "slope_95": _slope_interval(estimate, realised),
        "intercept": float(realised.mean() - slope * estimate.mean()),
        "correlation": float(np.corrcoef(estimate, realised)[0, 1]),
        "sign_agreement": float(agree[estimate != 0].mean()),
        "mean_estimate": float(estimate.mean()),
        "mean_realised": float(realised.mean()),
        "overestimate": float(estimate.mean() / realised.mean()) if realised.mean() != 0 else float("nan"),
    }


def measure(out: Path, algos: list[str] | None = None) -> list[dict[str, Any]]:
    """The calibration of each (algorithm, task, variant) of the finished runs under ``out/runs``."""
    groups: dict[tuple[str, str, str], dict[str, list]] = {}
    for marker in sorted((out / "runs").glob("*/final_eval.json")):
        try:
            record = json.loads(marker.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        log = run_log(record, out, None)
        if log is None or (algos and record["algo"] not in algos):
            continue
        pairs = update_pairs(log)
        if not pairs["predicted"]:  # not an MMD method
            continue
        group = groups.setdefault((record["algo"], record["env"], record["variant"]), {"seeds": [], "pairs": {}})
        group["seeds"].append(record["seed"])
        for name, values in pairs.items():
            group["pairs"].setdefault(name, []).extend(values)
    rows = []
    for (algo, env, variant), group in sorted(groups.items()):
        noise = [realised for _, realised in group["pairs"]["none"]]
        rows.append({
            "algo": algo, "env": env, "variant": variant, "seeds": sorted(group["seeds"]),
            **{name: calibration(group["pairs"][name]) for name in ESTIMATES},
            **{case: violation_split(group["pairs"][case]) for case in ("bound", "free")},
            "no_step": {"updates": len(noise), "realised_std": float(np.std(noise)) if len(noise) > 1 else None},
        })  # fmt: skip
    return rows


def _cell(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    return f"{value:.{digits}g}" if isinstance(value, float) else str(value)


def table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| method | task | variant | seeds | updates | slope [95%] | intercept | corr | sign | mean b.x / mean realised | "
        "no-step updates | realised std there | reweighted: slope | sign |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for row in rows:
        b, w, noise = row["predicted"], row["reweighted"], row["no_step"]
        interval = f"{_cell(b.get('slope'))} [{_cell(b['slope_95'][0])}, {_cell(b['slope_95'][1])}]" if "slope" in b else "-"
        lines.append(
            f"| {row['algo']} | {row['env']} | {row['variant']} | {len(row['seeds'])} | {b['updates']} | {interval} | "
            f"{_cell(b.get('intercept'))} | "
            f"{_cell(b.get('correlation'), 2)} | {_cell(b.get('sign_agreement'), 2)} | {_cell(b.get('overestimate'))} | "
            f"{noise['updates']} | {_cell(noise['realised_std'])} | {_cell(w.get('slope'))} | "
            f"{_cell(w.get('sign_agreement'), 2)} |"
        )
    return "\n".join(lines) + "\n"


def split_table(rows: list[dict[str, Any]]) -> str:
    """Markdown of :func:`violation_split` for the methods that log the violation (ours)."""
    lines = [
        "| method | task | variant | updates | bound: slope on b.x [95%] | bound: slope on c [95%] | free: updates "
        "| free: slope on b.x [95%] | free: slope on c [95%] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]

    def slope(entry: dict[str, Any], key: str) -> str:
        if key not in entry:
            return "-"
        low, high = entry[f"{key}_95"]
        return f"{_cell(entry[key])} [{_cell(low)}, {_cell(high)}]"

    for row in rows:
        bound, free = row["bound"], row["free"]
        if not bound["updates"] and not free["updates"]:
            continue
        lines.append(
            f"| {row['algo']} | {row['env']} | {row['variant']} | {bound['updates']} | {slope(bound, 'slope')} "
            f"| {slope(bound, 'violation_slope')} | {free['updates']} | {slope(free, 'slope')} "
            f"| {slope(free, 'violation_slope')} |"
        )
    return "\n".join(lines) + "\n"


def prediction(args: argparse.Namespace) -> None:
    out = Path(args.out)
    rows = measure(out, args.algos)
    if not rows:
        raise SystemExit(f"no finished run of an MMD method with a log under {out / 'runs'}")
    into = Path(args.into) if args.into else out
    into.mkdir(parents=True, exist_ok=True)
    (into / "prediction.json").write_text(json.dumps(rows, indent=2) + "\n")
    (into / "prediction.md").write_text(table(rows))
    (into / "prediction_split.md").write_text(split_table(rows))
    print(table(rows), end="")
