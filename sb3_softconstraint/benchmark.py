"""Benchmark harness: the paper's Table 1 and ablations, run through rl-zoo3 and reported beside the paper.

    # run (resumable: finished runs are skipped, interrupted ones restart), then aggregate
    python -m sb3_softconstraint.benchmark run --envs InvertedDoublePendulum-v5 --seeds 0 1 2 \\
        --budget 500000 --workers 2 --out results/pilot
    python -m sb3_softconstraint.benchmark report --out results/pilot
    # an ablation preset instead of Table 1's methods
    python -m sb3_softconstraint.benchmark run --preset tolerance --envs HalfCheetah-v5 --seeds 0 --out results/ablation
    # inside a fixed time window: start nothing after 120 minutes, let the runs in progress finish
    python -m sb3_softconstraint.benchmark run --envs Hopper-v5 --budget 1000000 --no-start-after 120 --out results/h

Each run is ``python -m sb3_softconstraint.train`` (rl-zoo3's experiment manager with our hyperparameters)
in its own folder ``<out>/runs/<run id>/`` with the zoo's logs (``evaluations.npz``, monitor files,
model, VecNormalize statistics). Its final policy is then evaluated over ``--final-episodes`` episodes
(deterministic, the original dense reward) into ``final_eval.json``, which marks the run as finished.

``report`` writes ``runs.csv`` (every run), ``table.md`` (mean +- std over seeds per method and task,
the paper's Table 1 beside it, steps/s per method), ``iqm.md`` / ``iqm.json`` (rliable's IQM with 95%
stratified-bootstrap intervals of returns normalised as (R - random) / (demo - random)) and one
learning-curve PNG per task from the zoo's ``evaluations.npz``.
"""

import argparse
import contextlib
import csv
import json
import os
import re
import shlex
import shutil
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_softconstraint.common.guided import PROJECT_ROOT
from sb3_softconstraint.common.versions import installed_versions

try:
    import fcntl
except ImportError:  # Windows: only the pid in running.json guards a run
    fcntl = None  # type: ignore[assignment]
from sb3_softconstraint.zoo import ALGORITHMS

DEMO_ROOT = PROJECT_ROOT / "demos"

#: Table 1 of the paper: mean and std of the final policy's exact (dense) return over 5 seeds.
PAPER_TABLE1: dict[str, dict[str, tuple[float, float]]] = {
    "ppo": {
        "MountainCarContinuous-v0": (-0.74, 9.61), "InvertedDoublePendulum-v5": (302.77, 37.09),
        "Hopper-v5": (17.09, 13.54), "Walker2d-v5": (1.54, 5.75), "HalfCheetah-v5": (978.84, 665.61),
        "Ant-v5": (-2332.95, 2193.85),
    },
    "mmd_il": {
        "MountainCarContinuous-v0": (82.99, 4.57), "InvertedDoublePendulum-v5": (218.43, 13.72),
        "Hopper-v5": (118.66, 0.38), "Walker2d-v5": (8.88, 6.07), "HalfCheetah-v5": (161.74, 219.85),
        "Ant-v5": (967.83, 0.87),
    },
    "pretrain": {
        "MountainCarContinuous-v0": (83.35, 6.32), "InvertedDoublePendulum-v5": (8928.79, 388.61),
        "Hopper-v5": (1356.47, 470.43), "Walker2d-v5": (2607.38, 301.94), "HalfCheetah-v5": (3831.96, 150.30),
        "Ant-v5": (-5377.25, 1682.56),
    },
    "pofd": {
        "MountainCarContinuous-v0": (45.01, 28.16), "InvertedDoublePendulum-v5": (628.47, 69.36),
        "Hopper-v5": (32.13, 24.23), "Walker2d-v5": (-1.48, 0.03), "HalfCheetah-v5": (2801.59, 66.03),
        "Ant-v5": (-68.59, 19.17),
    },
    "penalty": {
        "MountainCarContinuous-v0": (-120.29, 48.30), "InvertedDoublePendulum-v5": (1902.95, 210.41),
        "Hopper-v5": (1225.03, 296.52), "Walker2d-v5": (286.23, 12.46), "HalfCheetah-v5": (1517.68, 35.85),
        "Ant-v5": (-3711.12, 794.97),
    },
    "penalty_ann": {
        "MountainCarContinuous-v0": (79.00, 1.04), "InvertedDoublePendulum-v5": (1671.78, 108.80),
        "Hopper-v5": (1220.10, 112.74), "Walker2d-v5": (282.00, 6.70), "HalfCheetah-v5": (2592.94, 870.04),
        "Ant-v5": (-116.89, 88.01),
    },
    "softcon": {
        "MountainCarContinuous-v0": (83.46, 1.42), "InvertedDoublePendulum-v5": (9331.40, 5.95),
        "Hopper-v5": (2329.89, 125.85), "Walker2d-v5": (3483.78, 269.59), "HalfCheetah-v5": (4106.69, 95.47),
        "Ant-v5": (2645.58, 118.55),
    },
}  # fmt: skip
PAPER_DEMO_RETURN = {
    "MountainCarContinuous-v0": 81.25, "InvertedDoublePendulum-v5": 1488.28, "Hopper-v5": 969.71,
    "Walker2d-v5": 1843.75, "HalfCheetah-v5": 2109.80, "Ant-v5": 1942.05,
}  # fmt: skip
METHOD_NAMES = {
    "ppo": "PPO", "trpo": "TRPO", "mmd_il": "MMD-IL", "pretrain": "Pre-train", "pofd": "POfD",
    "penalty": "Penalty", "penalty_ann": "Penalty + Ann.", "softcon": "Ours (SoftConstraintTRPO)",
}  # fmt: skip
TABLE1_ALGOS = ["ppo", "mmd_il", "pretrain", "pofd", "penalty", "penalty_ann", "softcon"]


@dataclass(frozen=True)
class RunSpec:
    """One (algorithm, task, seed, variant) run; ``params`` are hyperparameter overrides (``-params``)."""

    algo: str
    env: str
    seed: int
    budget: int
    variant: str = "default"
    params: dict[str, Any] = field(default_factory=dict)

    @property
    def run_id(self) -> str:
        return f"{self.algo}__{self.env}__{self.variant}__s{self.seed}__{self.budget}"


# ---------------------------------------------------------------------------- presets
def _demo_file(env: str, name: str) -> Path:
    return DEMO_ROOT / env / name


def derived_demos(out: Path, env: str, kind: str, value: float, seed: int) -> Path:
    """A demo file for an ablation: ``amount`` subsamples imperfect_many, ``quality`` mixes expert into it."""
    from sb3_softconstraint.common.demos import Demonstrations

    path = out / "demos" / env / f"{kind}_{value:g}_seed{seed}.npz"
    if path.exists():
        return path
    many = Demonstrations.load(_demo_file(env, "imperfect_many.npz"))
    if kind == "amount":
        demos = many.subsample(int(value), seed=seed)
    else:
        expert = Demonstrations.load(_demo_file(env, "expert.npz"))
        demos = many.mix(expert, ratio=value, seed=seed, n_pairs=min(len(many), len(expert)))
    path.parent.mkdir(parents=True, exist_ok=True)
    demos.save(path)
    return path


#: characters a variant may have: it is part of every run folder's name
_VARIANT_NAME = re.compile(r"[A-Za-z0-9._=,:+-]+")


def build_specs(args: argparse.Namespace) -> list[RunSpec]:
    specs: list[RunSpec] = []
    for env in args.envs:
        for seed in args.seeds:
            if args.preset == "table1":
                overrides = dict(item.split(":", 1) for item in args.params)
                variant = args.variant or ",".join(f"{k}={v}" for k, v in overrides.items()) or "default"
                if not _VARIANT_NAME.fullmatch(variant):
                    raise ValueError(f"variant {variant!r} names run folders: use --variant NAME (letters, digits, ._=,:+-)")
                parsed = {key: _literal(value) for key, value in overrides.items()}
                specs += [RunSpec(algo, env, seed, args.budget, variant, parsed) for algo in args.algos]
            elif args.preset == "tolerance":
                # Paper Sec. 5.4: fixed tolerance (no annealing), on the paper's raw MMD^2 scale.
                for d0 in (1.0, 0.1, 1e-3, 1e-6):
                    params = {"tolerance": d0, "tolerance_scale": "absolute", "tolerance_growth": 0.0}
                    specs.append(RunSpec("softcon", env, seed, args.budget, f"d0={d0:g}", params))
            elif args.preset == "annealing":
                # Paper Sec. 5.4, "Fixed vs. Annealing": the two not-too-large d_0 (absolute scale) x epsilon.
                for d0 in (1e-3, 1e-6):
                    for eps in (0.0, 2e-3, 1e-3, 1e-6):
                        params = {"tolerance": d0, "tolerance_scale": "absolute", "tolerance_growth": eps}
                        specs.append(RunSpec("softcon", env, seed, args.budget, f"d0={d0:g},eps={eps:g}", params))
            elif args.preset in ("amount", "quality"):
                values = (50, 100, 500, 1000, 2000, 5000) if args.preset == "amount" else (0.0, 0.25, 0.5, 0.75, 1.0)
                for value in values:
                    demos = derived_demos(Path(args.out), env, args.preset, value, seed)
                    for algo in ("softcon", "pretrain", "pofd"):  # the methods of paper Fig. 3
                        specs.append(RunSpec(algo, env, seed, args.budget, f"{args.preset}={value:g}", {"demos": str(demos)}))
    return specs


def _literal(text: str) -> Any:
    """A ``--params`` value: a Python literal when it parses as one, else the string itself."""
    import ast

    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


# ---------------------------------------------------------------------------- running
def _params_args(params: dict[str, Any]) -> list[str]:
    return ["-params", *(f"{key}:{json.dumps(value) if isinstance(value, str) else value}" for key, value in params.items())]


def train_command(spec: RunSpec, folder: Path, eval_freq: int, eval_episodes: int) -> list[str]:
    command = [
        sys.executable, "-m", "sb3_softconstraint.train", "--algo", spec.algo, "--env", spec.env,
        "--seed", str(spec.seed), "-n", str(spec.budget), "-f", str(folder), "--eval-freq", str(eval_freq),
        "--eval-episodes", str(eval_episodes), "--num-threads", "1",
    ]  # fmt: skip
    return command + (_params_args(spec.params) if spec.params else [])


def zoo_run_folder(folder: Path, spec: RunSpec) -> Path:
    return folder / spec.algo / f"{spec.env}_1"


def final_evaluation(spec: RunSpec, run_folder: Path, n_episodes: int) -> dict[str, Any]:
    """The final policy over ``n_episodes`` episodes of the exact (dense) reward, deterministic actions."""
    from rl_zoo3.utils import ALGOS
    from stable_baselines3.common.evaluation import evaluate_policy
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_softconstraint.envs import make_sparse_vec_env
    from sb3_softconstraint.zoo import register

    register()
    model = ALGOS[spec.algo].load(run_folder / f"{spec.env}.zip", device="cpu")
    env = make_sparse_vec_env(spec.env, n_envs=1, seed=10_000 + spec.seed)
    stats = run_folder / spec.env / "vecnormalize.pkl"
    if stats.exists():
        env = VecNormalize.load(str(stats), env)
        env.training, env.norm_reward = False, False
    # The sparse wrapper keeps a Monitor inside, so the episode returns evaluate_policy reads are dense.
    returns, lengths = evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True)
    return {"mean": float(np.mean(returns)), "std": float(np.std(returns)), "returns": list(map(float, returns)),
            "lengths": list(map(int, lengths))}  # fmt: skip


#: packages whose installed versions each run's ``final_eval.json`` keeps: the physics and the learning code
RECORDED_PACKAGES = ("mujoco", "gymnasium", "torch", "numpy", "stable-baselines3", "sb3-contrib", "rl-zoo3")


def package_versions() -> dict[str, str]:
    return installed_versions(RECORDED_PACKAGES)


class RunInProgress(RuntimeError):
    """The run's folder belongs to a live process (another ``benchmark run`` on the same ``--out``)."""


#: written into a run's folder while a process works on it: {"pid": ...}
OWNER_FILE = "running.json"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


@contextlib.contextmanager
def _exclusive(lock_path: Path) -> Iterator[bool]:
    """Hold an exclusive ``flock`` on ``lock_path`` for the block (True), or yield False if another holder has it.

    The kernel drops the lock when its process dies, so a killed invocation leaves no stale claim. The file is
    removed on release; a process that opened it just before is told apart by its inode and tries again.
    """
    if fcntl is None:
        yield True
        return
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        handle = open(lock_path, "a")  # noqa: SIM115 (held across the yield, closed below)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            yield False
            return
        try:
            current = os.stat(lock_path).st_ino == os.fstat(handle.fileno()).st_ino
        except FileNotFoundError:
            current = False
        if current:
            break
        handle.close()
    try:
        yield True
    finally:
        lock_path.unlink(missing_ok=True)
        handle.close()


def final_eval_path(out: Path, spec: RunSpec) -> Path:
    """The run's ``final_eval.json``: its existence marks the run finished."""
    return out / "runs" / spec.run_id / "final_eval.json"


def execute(spec: RunSpec, out: Path, eval_freq: int, eval_episodes: int, final_episodes: int) -> dict[str, Any]:
    """Run one spec unless its ``final_eval.json`` exists; a half-written folder is wiped and rerun.

    A run is claimed with a lock on ``runs/<run_id>.lock`` held while it trains, so two invocations sharing
    ``--out`` never take or wipe each other's runs, even when started in the same instant. The folder's
    ``running.json`` names the owner; one naming a live process (an older invocation without the lock) is also
    left alone (:class:`RunInProgress`), and a dead owner means an interrupted run.
    """
    marker = final_eval_path(out, spec)
    folder = marker.parent
    if marker.exists():
        return json.loads(marker.read_text())
    with _exclusive(out / "runs" / f"{spec.run_id}.lock") as claimed:
        if not claimed:
            raise RunInProgress(f"{spec.run_id} is locked by another invocation; left to it")
        if marker.exists():  # finished while we waited for the lock
            return json.loads(marker.read_text())
        return _execute_claimed(spec, folder, eval_freq, eval_episodes, final_episodes)


def _execute_claimed(spec: RunSpec, folder: Path, eval_freq: int, eval_episodes: int, final_episodes: int) -> dict[str, Any]:
    marker = folder / "final_eval.json"
    owner = folder / OWNER_FILE
    if owner.exists():
        pid = int(json.loads(owner.read_text())["pid"])
        if pid != os.getpid() and _alive(pid):
            raise RunInProgress(f"{spec.run_id} is being run by process {pid}; left to it")
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    owner.write_text(json.dumps({"pid": os.getpid()}) + "\n")
    command = train_command(spec, folder, eval_freq, eval_episodes)
    (folder / "command.txt").write_text(shlex.join(command) + "\n")  # quoted: pastes back into a shell
    versions = package_versions()  # read as the run starts: what it trains under
    try:
        start = time.perf_counter()
        with open(folder / "train.log", "w") as log:
            result = subprocess.run(command, cwd=PROJECT_ROOT, stdout=log, stderr=subprocess.STDOUT, env={**os.environ})
        wall = time.perf_counter() - start
        if result.returncode != 0:
            raise RuntimeError(f"{spec.run_id} failed (exit {result.returncode}); see {folder / 'train.log'}")
        evaluation = final_evaluation(spec, zoo_run_folder(folder, spec), final_episodes)
        record = {**asdict(spec), "run_id": spec.run_id, "train_wall_s": wall, "steps_per_s": spec.budget / wall,
                  "final_episodes": final_episodes, "final_mean": evaluation["mean"], "final_std": evaluation["std"],
                  "final_returns": evaluation["returns"], "versions": versions}  # fmt: skip
        marker.write_text(json.dumps(record, indent=2) + "\n")
    finally:  # finished or failed, the folder is nobody's now: a failed one is rerun by the next invocation
        owner.unlink(missing_ok=True)
    return record


def _record_invocation(out: Path, specs: list[RunSpec], command: str) -> None:
    """Add this invocation to the folder's ``specs.json`` and ``command.txt`` without dropping earlier ones, so a
    later subset invocation (``--seeds 1 --algos ppo``) into the same folder leaves the full grid on record."""
    known = json.loads((out / "specs.json").read_text()) if (out / "specs.json").exists() else []
    ids = {RunSpec(**entry).run_id for entry in known}
    known += [asdict(spec) for spec in specs if spec.run_id not in ids]
    (out / "specs.json").write_text(json.dumps(known, indent=2) + "\n")
    commands = (out / "command.txt").read_text().splitlines() if (out / "command.txt").exists() else []
    if command not in commands:
        (out / "command.txt").write_text("\n".join([*commands, command]) + "\n")


class _StartWindow:
    """How many runs one invocation may still start (``--max-runs``) and until when (``--no-start-after``).

    Only starting is limited: a run that has begun always trains to its end, so an invocation given a time window
    ends with every run it started finished and no folder left half written.
    """

    def __init__(self, max_runs: int | None, minutes: float | None) -> None:
        self.max_runs, self.minutes = max_runs, minutes
        self.started, self.begin = 0, time.monotonic()
        self.reason = ""
        self._lock = threading.Lock()

    def claim(self) -> bool:
        with self._lock:
            if self.max_runs is not None and self.started >= self.max_runs:
                self.reason = f"--max-runs {self.max_runs} reached"
                return False
            if self.minutes is not None and time.monotonic() - self.begin >= 60 * self.minutes:
                self.reason = f"--no-start-after {self.minutes:g} minutes passed"
                return False
            self.started += 1
            return True

    def release(self) -> None:
        """Give back a claim whose run turned out to belong to another invocation."""
        with self._lock:
            self.started -= 1


def run(args: argparse.Namespace) -> None:
    if args.max_runs is not None and args.max_runs < 0:
        raise ValueError(f"--max-runs {args.max_runs}: give 0 or more runs")
    out = Path(args.out)
    specs = build_specs(args)
    out.mkdir(parents=True, exist_ok=True)
    _record_invocation(out, specs, shlex.join(["python", "-m", "sb3_softconstraint.benchmark", *sys.argv[1:]]))
    eval_freq = args.eval_freq or max(args.budget // 20, 1)
    window = _StartWindow(args.max_runs, args.no_start_after)

    def job(spec: RunSpec) -> None:
        if not final_eval_path(out, spec).exists() and not window.claim():  # a finished run is read back, not counted
            print(f"not started ({window.reason}): {spec.run_id}", flush=True)
            return
        try:
            record = execute(spec, out, eval_freq, args.eval_episodes, args.final_episodes)
            print(f"done {spec.run_id}: {record['final_mean']:.1f} +- {record['final_std']:.1f}", flush=True)
        except RunInProgress as busy:
            window.release()
            print(f"skipped: {busy}", flush=True)
        except Exception as error:  # one failed run must not stop the others
            print(f"FAILED {spec.run_id}: {error}", flush=True)

    # Threads only wait on the training subprocesses: N workers = N processes, one core each.
    with ThreadPoolExecutor(max_workers=args.workers) as pool:
        list(pool.map(job, specs))


# ---------------------------------------------------------------------------- reporting
def load_records(out: Path) -> list[dict[str, Any]]:
    return [json.loads(path.read_text()) for path in sorted((out / "runs").glob("*/final_eval.json"))]


def random_returns() -> dict[str, float]:
    """Random-policy dense returns per task, from the committed calibration (``demos/calibration.json``)."""
    path = DEMO_ROOT / "calibration.json"
    if not path.exists():
        return {}
    data = json.loads(path.read_text())
    return {env: entry["random_policy"]["dense_mean"] for env, entry in data.items() if "random_policy" in entry}


def demo_returns() -> dict[str, float]:
    """Our shipped imperfect demo's return per task (from its manifest)."""
    result = {}
    for manifest in DEMO_ROOT.glob("*/manifest.json"):
        data = json.loads(manifest.read_text())
        value = data.get("imperfect", {}).get("mean_return")
        if value is not None:
            result[data.get("env", manifest.parent.name)] = float(value)
    return result


def write_table(records: list[dict[str, Any]], out: Path) -> None:
    groups: dict[tuple[str, str, str, int], list[dict[str, Any]]] = {}
    for record in records:
        groups.setdefault((record["env"], record["variant"], record["algo"], record["budget"]), []).append(record)
    demos = demo_returns()
    lines = [
        "| task | budget | variant | method | seeds | ours: mean +- std | paper Table 1 | steps/s (wall) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for (env, variant, algo, budget), group in sorted(groups.items()):
        finals = [record["final_mean"] for record in group]
        paper = PAPER_TABLE1.get(algo, {}).get(env) if variant == "default" else None
        paper_text = f"{paper[0]:.2f} +- {paper[1]:.2f}" if paper else "-"
        speed = np.mean([record["steps_per_s"] for record in group])
        lines.append(
            f"| {env} | {budget:,} | {variant} | {METHOD_NAMES.get(algo, algo)} | {len(group)} | "
            f"{np.mean(finals):.2f} +- {np.std(finals):.2f} | {paper_text} | {speed:.0f} |"
        )
    shown = [f"{env} {demos[env]:.2f} / {PAPER_DEMO_RETURN[env]:.2f}" for env in sorted(demos) if env in PAPER_DEMO_RETURN]
    lines += ["", "Demo returns (ours / paper): " + ", ".join(shown)]
    (out / "table.md").write_text("\n".join(lines) + "\n")


def _short(value: float) -> str:
    return f"{value:.1f}" if abs(value) < 100 else f"{value:.0f}"


def write_seed_table(records: list[dict[str, Any]], out: Path) -> None:
    """``seeds.md``: every run's final return by seed per task, budget and variant (best mean first), with the IQM of
    the demo-normalised return on that task alone."""
    groups: dict[tuple[str, int, str], dict[str, dict[int, float]]] = {}
    for record in records:
        key = (record["env"], record["budget"], record["variant"])
        groups.setdefault(key, {}).setdefault(record["algo"], {})[int(record["seed"])] = float(record["final_mean"])
    randoms, demos = random_returns(), demo_returns()
    lines = []
    for (env, budget, variant), methods in sorted(groups.items()):
        seeds = sorted({seed for finals in methods.values() for seed in finals})
        iqm: dict[str, tuple[float, float, float]] = {}
        if env in demos:  # this task alone, normalised as in iqm.md
            low = randoms.get(env, 0.0)
            iqm = iqm_intervals({algo: (np.array([list(finals.values())]).T - low) / (demos[env] - low)
                                 for algo, finals in sorted(methods.items())})  # fmt: skip
        lines += [f"### {env}, {budget:,} steps, {variant}", ""]
        head = " | ".join(f"seed {seed}" for seed in seeds)
        lines.append(f"| method | {head} | mean +- std (runs) | IQM [95% CI] | paper Table 1 |")
        lines.append("|---|" + "---|" * len(seeds) + "---|---|---|")
        for algo, finals in sorted(methods.items(), key=lambda item: -np.mean(list(item[1].values()))):
            values = np.array(list(finals.values()))
            paper = PAPER_TABLE1.get(algo, {}).get(env) if variant == "default" else None
            cells = " | ".join(_short(finals[seed]) if seed in finals else "-" for seed in seeds)
            interval = f"{iqm[algo][0]:.2f} [{iqm[algo][1]:.2f}, {iqm[algo][2]:.2f}]" if algo in iqm else "-"
            lines.append(
                f"| {METHOD_NAMES.get(algo, algo)} | {cells} | {_short(values.mean())} +- {_short(values.std())} "
                f"({len(values)}) | {interval} | {f'{paper[0]:.2f} +- {paper[1]:.2f}' if paper else '-'} |"
            )
        lines.append("")
    (out / "seeds.md").write_text("\n".join(lines))


def iqm_intervals(scores: dict[str, np.ndarray]) -> dict[str, tuple[float, float, float]]:
    """rliable's IQM and 95% stratified-bootstrap interval per method; ``scores[method]`` is (runs, tasks)."""
    from rliable import library as rly
    from rliable import metrics

    point, intervals = rly.get_interval_estimates(scores, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=2000)
    return {algo: (float(point[algo][0]), float(intervals[algo][0][0]), float(intervals[algo][1][0])) for algo in scores}


def write_iqm(records: list[dict[str, Any]], out: Path) -> None:
    """rliable's IQM with 95% stratified-bootstrap intervals, returns normalised by the demo (and random) return."""
    randoms, demos = random_returns(), demo_returns()
    table1 = [record for record in records if record["variant"] == "default" and record["env"] in demos]
    envs = sorted({record["env"] for record in table1})
    scores: dict[str, np.ndarray] = {}
    for algo in sorted({record["algo"] for record in table1}):
        per_env = []
        for env in envs:
            finals = [r["final_mean"] for r in table1 if r["algo"] == algo and r["env"] == env]
            low = randoms.get(env, 0.0)
            per_env.append([(value - low) / (demos[env] - low) for value in finals])
        n_seeds = min(len(values) for values in per_env)
        if n_seeds == 0:
            continue
        scores[algo] = np.array([values[:n_seeds] for values in per_env]).T  # (runs, tasks)
    if not scores:
        return
    estimates = iqm_intervals(scores)
    result = {algo: {"iqm": estimates[algo][0], "ci95": list(estimates[algo][1:]), "runs_per_task": int(scores[algo].shape[0])}
              for algo in scores}  # fmt: skip
    (out / "iqm.json").write_text(json.dumps({"tasks": envs, "normalisation": "(R - random) / (demo - random)",
                                              "methods": result}, indent=2) + "\n")  # fmt: skip
    lines = ["| method | IQM of normalised return | 95% CI | runs per task |", "|---|---|---|---|"]
    for algo, value in sorted(result.items(), key=lambda item: -item[1]["iqm"]):
        low, high = value["ci95"]
        name, runs = METHOD_NAMES.get(algo, algo), value["runs_per_task"]
        lines.append(f"| {name} | {value['iqm']:.3f} | [{low:.3f}, {high:.3f}] | {runs} |")
    lines.append(f"\nTasks: {', '.join(envs)}; normalisation (R - random) / (demo - random).")
    (out / "iqm.md").write_text("\n".join(lines) + "\n")


def write_curves(records: list[dict[str, Any]], out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    for env in sorted({record["env"] for record in records}):
        figure, axis = plt.subplots(figsize=(7, 4.5))
        series: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        for record in records:
            if record["env"] != env:
                continue
            spec = RunSpec(record["algo"], env, record["seed"], record["budget"], record["variant"])
            path = zoo_run_folder(out / "runs" / spec.run_id, spec) / "evaluations.npz"
            if path.exists():
                data = np.load(path)
                label = METHOD_NAMES.get(spec.algo, spec.algo) + ("" if spec.variant == "default" else f" [{spec.variant}]")
                series.setdefault(label, []).append((data["timesteps"], data["results"].mean(axis=1)))
        for label, runs in sorted(series.items()):
            length = min(len(steps) for steps, _ in runs)
            steps = runs[0][0][:length]
            values = np.array([returns[:length] for _, returns in runs])
            axis.plot(steps, values.mean(axis=0), label=f"{label} ({len(runs)})")
            if len(runs) > 1:
                axis.fill_between(steps, values.min(axis=0), values.max(axis=0), alpha=0.15)
        if env in PAPER_DEMO_RETURN:
            axis.axhline(PAPER_DEMO_RETURN[env], color="grey", linestyle="--", linewidth=1, label="paper's demo return")
        axis.set(title=f"{env} (sparse reward; dense evaluation return)", xlabel="environment steps", ylabel="return")
        axis.legend(fontsize=7)
        figure.tight_layout()
        figure.savefig(out / f"curves_{env}.png", dpi=110)
        plt.close(figure)


def report(args: argparse.Namespace) -> None:
    out = Path(args.out)
    records = load_records(out)
    if not records:
        raise SystemExit(f"no finished runs under {out / 'runs'}")
    columns = ["run_id", "algo", "env", "variant", "seed", "budget", "final_mean", "final_std", "final_episodes",
               "steps_per_s", "train_wall_s", "mujoco"]  # fmt: skip
    with open(out / "runs.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, fieldnames=columns, extrasaction="ignore")
        writer.writeheader()
        # the MuJoCo version a run trained under; empty for runs finished before final_eval.json kept versions
        writer.writerows({**record, "mujoco": record.get("versions", {}).get("mujoco", "")} for record in records)
    write_table(records, out)
    write_seed_table(records, out)
    write_iqm(records, out)
    write_curves(records, out)
    print((out / "table.md").read_text())


#: a README block kept equal to one section of a results folder's seeds.md (``benchmark readme``)
_README_BLOCK = re.compile(r"(<!-- seeds: (?P<path>\S+) :: (?P<heading>[^>]+?) -->\n)(?P<body>.*?)(<!-- /seeds -->)", re.S)


def seed_table_section(path: Path, heading: str) -> str:
    """The table under ``### <heading>`` in a seeds.md."""
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist: run `benchmark report --out {path.parent}` first")
    sections = {
        block.split("\n", 1)[0].strip(): block.split("\n", 1)[1].strip() + "\n" for block in path.read_text().split("### ")[1:]
    }
    if heading not in sections:
        raise KeyError(f"{path} has no section {heading!r}; it has: {', '.join(sections)}")
    return sections[heading]


def sync_readme(text: str, root: Path) -> str:
    """``text`` with every ``<!-- seeds: PATH :: HEADING -->`` ... ``<!-- /seeds -->`` block refilled from PATH."""
    return _README_BLOCK.sub(
        lambda m: m.group(1) + seed_table_section(root / m.group("path"), m.group("heading")) + m.group(5), text
    )


def readme(args: argparse.Namespace) -> None:
    path = Path(args.file)
    text = path.read_text()
    synced = sync_readme(text, path.parent)
    if args.check:
        if synced != text:
            raise SystemExit(f"{path}: its result tables differ from the seeds.md they quote; run `benchmark readme`")
        return
    path.write_text(synced)
    print(f"{path}: {len(_README_BLOCK.findall(text))} result tables refreshed")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True)
    run_parser = commands.add_parser("run", help="run (algorithm x task x seed), resumable")
    run_parser.add_argument("--preset", choices=["table1", "amount", "quality", "tolerance", "annealing"], default="table1")
    run_parser.add_argument("--algos", nargs="+", default=TABLE1_ALGOS, choices=sorted([*ALGORITHMS, "ppo", "trpo"]))
    run_parser.add_argument("--envs", nargs="+", default=["InvertedDoublePendulum-v5", "Hopper-v5"])
    run_parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    run_parser.add_argument("--budget", type=int, default=500_000, help="environment steps per run")
    run_parser.add_argument(
        "--params", nargs="*", default=[], help="hyperparameter overrides key:value for every run (a variant of its own)"
    )
    run_parser.add_argument("--variant", default=None, help="name of the --params variant (default: the overrides joined)")
    run_parser.add_argument("--workers", type=int, default=2, help="training processes at a time (one core each)")
    run_parser.add_argument("--eval-freq", type=int, default=0, help="zoo evaluation period (default: budget / 20)")
    run_parser.add_argument("--eval-episodes", type=int, default=5, help="episodes per periodic evaluation")
    run_parser.add_argument("--final-episodes", type=int, default=50, help="episodes of the final evaluation")
    run_parser.add_argument(
        "--max-runs", type=int, default=None, help="train at most N runs in this invocation (finished ones are not counted)"
    )
    run_parser.add_argument(
        "--no-start-after", type=float, default=None, metavar="MINUTES",
        help="start no run once MINUTES have passed since this invocation began; runs already training finish",
    )  # fmt: skip
    run_parser.add_argument("--out", default="results/benchmark")
    report_parser = commands.add_parser("report", help="aggregate finished runs into tables, IQM and curves")
    report_parser.add_argument("--out", default="results/benchmark")
    readme_parser = commands.add_parser("readme", help="refill the README's result tables from the seeds.md they quote")
    readme_parser.add_argument("--file", default=str(PROJECT_ROOT / "README.md"))
    readme_parser.add_argument("--check", action="store_true", help="only fail if a table differs")
    args = parser.parse_args(argv)
    {"run": run, "report": report, "readme": readme}[args.command](args)


if __name__ == "__main__":
    main()
