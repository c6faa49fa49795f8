"""What a final policy's dense return is made of: the reward terms a task reports in ``info``, per episode.

Gymnasium's MuJoCo v5 tasks report each term of their reward in the step's ``info``, signed so that they sum to
the reward: ``reward_forward``, ``reward_ctrl``, ``reward_contact``, ``reward_survive`` on the locomotion tasks,
``reward_survive``, ``distance_penalty`` and ``velocity_penalty`` on InvertedDoublePendulum-v5. ``benchmark
components`` replays the final policy of each finished run whose model is on this machine (``<env>.zip``; the
committed run folders leave the models out) for a few deterministic episodes, seeded as the final evaluation, and
sums each term per episode. It also records the episode's length, whether it ended by termination (a fall; the goal
on MountainCarContinuous-v0) rather than the time limit, and the torso's last x coordinate. Since the replay is
seeded as the final evaluation, its episodes are that evaluation's first ones; each entry says whether their dense
returns equal those in the run's ``final_eval.json`` (they need not on another CPU model: MuJoCo's and torch's
floats differ between CPUs).
``components.json`` keeps the runs measured earlier, so a machine without some models adds to the file rather
than emptying it; ``components.md`` averages each task's runs per method.
"""

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from sb3_softconstraint.paper import METHOD_NAMES
from sb3_softconstraint.tools.benchmark.execution import load_final_policy
from sb3_softconstraint.tools.benchmark.report import load_records
from sb3_softconstraint.tools.benchmark.spec import RunSpec, zoo_run_folder

#: The prefix and the suffix that name a reward term in a MuJoCo v5 task's ``info``.
TERM_PREFIX, TERM_SUFFIX = "reward_", "_penalty"


def is_reward_term(key: str) -> bool:
    """Whether the ``info`` key ``key`` is a term of the task's reward."""
    return key.startswith(TERM_PREFIX) or key.endswith(TERM_SUFFIX)


def episode_components(model: Any, env: Any, n_episodes: int) -> list[dict[str, Any]]:
    """``n_episodes`` deterministic episodes of ``model`` on the one-environment VecEnv ``env``: per episode the
    sum of each reward term, the dense return the Monitor inside the sparse wrapper recorded, the length, whether
    it terminated (rather than hit the time limit) and the last ``x_position``."""
    if env.num_envs != 1:
        raise ValueError(f"episode_components needs a VecEnv with one environment, got {env.num_envs}")
    episodes: list[dict[str, Any]] = []
    sums: dict[str, float] = {}
    obs = env.reset()
    while len(episodes) < n_episodes:
        action, _ = model.predict(obs, deterministic=True)
        obs, _, dones, infos = env.step(action)
        info = infos[0]
        for key, value in info.items():
            if is_reward_term(key):
                sums[key] = sums.get(key, 0.0) + float(value)
        if dones[0]:
            episodes.append({
                "terms": sums, "dense_return": float(info["episode"]["r"]), "length": int(info["episode"]["l"]),
                "terminated": not info.get("TimeLimit.truncated", False), "x_position": info.get("x_position"),
            })  # fmt: skip
            sums = {}
    return episodes


def _summary(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    terms = sorted({key for episode in episodes for key in episode["terms"]})
    return {
        "episodes": len(episodes),
        "dense_return": _mean(episodes, "dense_return"),
        "terms": {key: float(np.mean([e["terms"].get(key, 0.0) for e in episodes])) for key in terms},
        "length": _mean(episodes, "length"),
        # False on a task that reports none or only some of its reward's terms (MountainCarContinuous-v0: none)
        "terms_sum_to_return": all(bool(np.isclose(sum(e["terms"].values()), e["dense_return"], rtol=1e-4, atol=1e-4))
                                   for e in episodes),
        "terminated": _mean(episodes, "terminated"),
        "x_position": float(np.mean([e["x_position"] for e in episodes])) if episodes[0]["x_position"] is not None
        else None,
    }  # fmt: skip


def _replays_final_eval(episodes: list[dict[str, Any]], final_returns: list[float] | None) -> bool | None:
    """Whether the replayed episodes' dense returns are the final evaluation's first ones; ``None`` when the run
    recorded fewer returns than were replayed (or none)."""
    if final_returns is None or len(final_returns) < len(episodes):
        return None
    replayed = [episode["dense_return"] for episode in episodes]
    return bool(np.allclose(replayed, final_returns[: len(episodes)], rtol=1e-6, atol=1e-6))


def _mean(entries: list[dict[str, Any]], key: str) -> float:
    return float(np.mean([entry[key] for entry in entries]))


def write_components_table(measured: dict[str, dict[str, Any]], out: Path) -> None:
    groups: dict[tuple[str, int], dict[tuple[str, str], list[dict[str, Any]]]] = {}
    for entry in measured.values():
        key = (entry["algo"], entry["variant"])
        groups.setdefault((entry["env"], entry["budget"]), {}).setdefault(key, []).append(entry)
    lines = [
        "What each method's final policy's dense return is made of (`benchmark components`): the reward terms the "
        "task reports, summed per episode over deterministic episodes seeded as the final evaluation, averaged over "
        "the episodes and then over the runs; the share of the episodes that ended by termination before the time "
        "limit (a fall on the MuJoCo tasks, the goal on MountainCarContinuous-v0), the episode length and the "
        "torso's last x coordinate.",
        "",
    ]
    for (env, budget), methods in sorted(groups.items()):
        terms = sorted({key for entries in methods.values() for entry in entries for key in entry["terms"]})
        names = [key.removeprefix(TERM_PREFIX) for key in terms]
        lines += [f"### {env}, {budget:,} steps", "",
                  "| method | runs | return | " + " | ".join(names) + " | terminated | length | last x |",
                  "|---|---|---|" + "---|" * len(names) + "---|---|---|"]  # fmt: skip
        rows = []
        for (algo, variant), entries in methods.items():
            name = METHOD_NAMES.get(algo, algo) + ("" if variant == "default" else f", {variant}")
            cells = [f"{np.mean([entry['terms'].get(key, 0.0) for entry in entries]):.1f}" for key in terms]
            xs = [entry["x_position"] for entry in entries if entry["x_position"] is not None]
            last_x = f"{np.mean(xs):.1f}" if xs else "-"
            tail = f"{_mean(entries, 'terminated'):.0%} | {_mean(entries, 'length'):.0f} | {last_x}"
            ret = _mean(entries, "dense_return")
            rows.append((ret, f"| {name} | {len(entries)} | {ret:.1f} | " + " | ".join(cells) + f" | {tail} |"))
        lines += [row for _, row in sorted(rows, reverse=True)] + [""]
        entries = [entry for group in methods.values() for entry in group]
        checked = [entry["replays_final_eval"] for entry in entries if entry.get("replays_final_eval") is not None]
        lines += [f"The replayed episodes' dense returns equal the final evaluation's first ones in {sum(checked)} of "
                  f"{len(checked)} runs that recorded them.", ""]  # fmt: skip
        summed = [entry["terms_sum_to_return"] for entry in entries if "terms_sum_to_return" in entry]
        if summed and not all(summed):
            lines += [f"The terms do not sum to the return in {len(summed) - sum(summed)} of {len(summed)} runs: the "
                      "task reports only some of its reward's terms.", ""]  # fmt: skip
    (out / "components.md").write_text("\n".join(lines))


def components(args: argparse.Namespace) -> None:
    """``benchmark components``: measure the runs of ``--envs`` whose model is here, keep the earlier ones."""
    out = Path(args.out)
    if args.episodes < 1:
        raise SystemExit(f"--episodes must be at least 1, got {args.episodes}")
    path = out / "components.json"
    measured: dict[str, dict[str, Any]] = json.loads(path.read_text()) if path.exists() else {}
    missing = 0
    for record in load_records(out):
        if args.envs and record["env"] not in args.envs:
            continue
        spec = RunSpec(record["algo"], record["env"], record["seed"], record["budget"], record["variant"])
        run_folder = zoo_run_folder(out / "runs" / spec.run_id, spec)
        if record["run_id"] in measured and measured[record["run_id"]]["episodes"] >= args.episodes:
            continue
        if not (run_folder / f"{spec.env}.zip").is_file():
            missing += 1
            continue
        model, env = load_final_policy(spec, run_folder)
        episodes = episode_components(model, env, args.episodes)
        env.close()
        replays = _replays_final_eval(episodes, record.get("final_returns"))
        measured[record["run_id"]] = {"algo": spec.algo, "env": spec.env, "seed": spec.seed, "budget": spec.budget,
                                      "variant": spec.variant, **_summary(episodes),
                                      "replays_final_eval": replays}  # fmt: skip
        note = "" if replays is not False else " (not the final evaluation's returns: another CPU or library version?)"
        print(f"{spec.run_id}: {measured[record['run_id']]['dense_return']:.1f} over {args.episodes} episodes{note}")
    path.write_text(json.dumps(dict(sorted(measured.items())), indent=1) + "\n")
    write_components_table(measured, out)
    print(f"{len(measured)} runs in {path}; {missing} finished runs skipped: their model is not on this machine")
