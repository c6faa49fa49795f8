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
"""

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_softconstraint.tools.benchmark.records import run_log
from sb3_softconstraint.tools.diagnostics import read_updates

#: the estimates of a step's MMD^2 change that are compared with the realised one
ESTIMATES = {"predicted": "train/predicted_mmd2_change", "reweighted": "train/reweighted_mmd2_change"}
BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED = 2000, 0


def update_pairs(log: Path) -> dict[str, list[tuple[float, float]]]:
    """(estimate, realised change) of each update followed by another, by estimate; ``"none"``: (0, realised) of the
    updates that took no step."""
    rows = [row for row in read_updates(log) if row.get("train/mmd2")]
    mmd2 = [float(row["train/mmd2"]) for row in rows]
    pairs: dict[str, list[tuple[float, float]]] = {"none": [], **{name: [] for name in ESTIMATES}}
    for row, now, after in zip(rows, mmd2, mmd2[1:], strict=False):
        realised = after - now
        if row.get("train/is_line_search_success") in ("0", "0.0") or not any(row.get(key) for key in ESTIMATES.values()):
            pairs["none"].append((0.0, realised))
        for name, key in ESTIMATES.items():
            if row.get(key):
                pairs[name].append((float(row[key]), realised))
    return pairs


def calibration(pairs: list[tuple[float, float]]) -> dict[str, Any]:
    """Slope (OLS of realised on estimate, with a bootstrap interval), correlation, sign agreement, mean ratio."""
    if len(pairs) < 3:
        return {"updates": len(pairs)}
    estimate, realised = np.array(pairs).T

    def slope(index: np.ndarray) -> float:
        x, y = estimate[index], realised[index]
        spread = np.var(x)
        return float(np.cov(x, y, bias=True)[0, 1] / spread) if spread > 0 else float("nan")

    rng = np.random.default_rng(BOOTSTRAP_SEED)
    every = np.arange(len(pairs))
    resampled = [slope(rng.integers(0, len(pairs), len(pairs))) for _ in range(BOOTSTRAP_RESAMPLES)]
    low, high = np.nanpercentile(resampled, [2.5, 97.5])
    agree = np.sign(estimate) == np.sign(realised)
    return {
        "updates": len(pairs),
        "slope": slope(every),
        "slope_95": [float(low), float(high)],
        "intercept": float(realised.mean() - slope(every) * estimate.mean()),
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


def prediction(args: argparse.Namespace) -> None:
    out = Path(args.out)
    rows = measure(out, args.algos)
    if not rows:
        raise SystemExit(f"no finished run of an MMD method with a log under {out / 'runs'}")
    into = Path(args.into) if args.into else out
    into.mkdir(parents=True, exist_ok=True)
    (into / "prediction.json").write_text(json.dumps(rows, indent=2) + "\n")
    (into / "prediction.md").write_text(table(rows))
    print(table(rows), end="")
