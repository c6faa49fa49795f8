"""Running a benchmark grid: (algorithm x task x seed x variant) runs through rl-zoo3, resumable, N processes at once.

Each run is ``python -m sb3_softconstraint.zoo.train`` (rl-zoo3's experiment manager with our hyperparameters)
in its own folder ``<out>/runs/<run id>/`` with the zoo's logs (``evaluations.npz``, monitor files,
model, VecNormalize statistics). Its final policy is then evaluated over ``--final-episodes`` episodes
(deterministic, the original dense reward) into ``final_eval.json``, which marks the run as finished.

The grid itself is a queue in an Optuna study (:mod:`~sb3_softconstraint.tools.benchmark.grid`): ``run`` enqueues it
(into ``<out>/grid.db`` without ``--storage``) and, with ``--workers N``, works it off with N local workers
(:mod:`~sb3_softconstraint.tools.benchmark.worker`), the same loop ``benchmark worker`` runs on other machines.
"""

import argparse
import contextlib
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
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sb3_softconstraint.common.versions import installed_versions

try:
    import fcntl
except ImportError:  # Windows: only the pid in running.json guards a run
    fcntl = None  # type: ignore[assignment]
from sb3_softconstraint.shipped import shipped_demos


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


def derived_demos(out: Path, env: str, kind: str, value: float, seed: int) -> Path:
    """A demo file for an ablation: ``amount`` subsamples imperfect_many, ``quality`` mixes expert into it."""
    from sb3_softconstraint.common.demos import Demonstrations

    path = out / "demos" / env / f"{kind}_{value:g}_seed{seed}.npz"
    if path.exists():
        return path
    many = Demonstrations.load(shipped_demos(env, "imperfect_many"))
    if kind == "amount":
        demos = many.subsample(int(value), seed=seed)
    else:
        expert = Demonstrations.load(shipped_demos(env, "expert"))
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


#: test hook: set to N seconds, every run is ``standin.py`` (a deterministic writer of zoo-like logs taking N seconds)
#: instead of rl-zoo3's training, and its final evaluation reads what the stand-in wrote. For the harness's own tests.
STANDIN_ENV = "SB3_SOFTCON_BENCHMARK_STANDIN"


def train_command(spec: RunSpec, folder: Path, eval_freq: int, eval_episodes: int) -> list[str]:
    standin = os.environ.get(STANDIN_ENV)
    trainer = [str(Path(__file__).with_name("standin.py"))] if standin else ["-m", "sb3_softconstraint.zoo.train"]
    command = [
        sys.executable, *trainer, "--algo", spec.algo, "--env", spec.env,
        "--seed", str(spec.seed), "-n", str(spec.budget), "-f", str(folder), "--eval-freq", str(eval_freq),
        "--eval-episodes", str(eval_episodes), "--num-threads", "1",
    ]  # fmt: skip
    return command + (_params_args(spec.params) if spec.params else [])


def zoo_run_folder(folder: Path, spec: RunSpec) -> Path:
    return folder / spec.algo / f"{spec.env}_1"


def load_final_policy(spec: RunSpec, run_folder: Path) -> tuple[Any, Any]:
    """A finished run's final model and its evaluation environment (seeded ``10_000 + seed``, statistics frozen)."""
    from rl_zoo3.utils import ALGOS
    from stable_baselines3.common.vec_env import VecNormalize

    from sb3_softconstraint.envs import make_sparse_vec_env
    from sb3_softconstraint.zoo.registration import register

    register()
    model = ALGOS[spec.algo].load(run_folder / f"{spec.env}.zip", device="cpu")
    env = make_sparse_vec_env(spec.env, n_envs=1, seed=10_000 + spec.seed)
    stats = run_folder / spec.env / "vecnormalize.pkl"
    if stats.exists():
        env = VecNormalize.load(str(stats), env)
        env.training, env.norm_reward = False, False
    return model, env


def final_evaluation(spec: RunSpec, run_folder: Path, n_episodes: int) -> dict[str, Any]:
    """The final policy over ``n_episodes`` episodes of the exact (dense) reward, deterministic actions."""
    if os.environ.get(STANDIN_ENV):
        return json.loads((run_folder / "standin_final.json").read_text())
    from stable_baselines3.common.evaluation import evaluate_policy

    model, env = load_final_policy(spec, run_folder)
    # The sparse wrapper keeps a Monitor inside, so the episode returns evaluate_policy reads are dense.
    returns, lengths = evaluate_policy(model, env, n_eval_episodes=n_episodes, deterministic=True, return_episode_rewards=True)
    return {"mean": float(np.mean(returns)), "std": float(np.std(returns)), "returns": list(map(float, returns)),
            "lengths": list(map(int, lengths))}  # fmt: skip


def training_progress(folder: Path, spec: RunSpec) -> tuple[int, float] | None:
    """(environment steps done, seconds of training) of a run in progress, from its logs: the last ``total_timesteps``
    and ``time_elapsed`` SB3's logger printed into ``train.log``, else the zoo's monitor files (steps of finished
    episodes); None before either says anything."""
    log = folder / "train.log"
    if log.exists():
        with open(log, "rb") as file:
            file.seek(max(file.seek(0, os.SEEK_END) - 16_384, 0))
            tail = file.read().decode(errors="replace")
        steps = re.findall(r"\|\s+total_timesteps\s+\|\s+(\d+)", tail)
        elapsed = re.findall(r"\|\s+time_elapsed\s+\|\s+([\d.]+)", tail)
        if steps:
            return int(steps[-1]), float(elapsed[-1]) if elapsed else 0.0
    steps, elapsed = 0, 0.0
    for monitor in zoo_run_folder(folder, spec).glob("*.monitor.csv"):
        try:
            text = monitor.read_text()
        except FileNotFoundError:  # an interrupted attempt's file, listed just before the run's start wiped it
            continue
        rows = [line.split(",") for line in text.splitlines()[2:] if line.count(",") >= 2]
        steps += sum(int(row[1]) for row in rows)
        elapsed = max([elapsed, *(float(row[2]) for row in rows)])
    return (steps, elapsed) if steps else None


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
    # quoted: pastes back into a shell; "python" for this interpreter's path, which names the machine
    (folder / "command.txt").write_text(shlex.join(["python", *command[1:]]) + "\n")
    versions = package_versions()  # read as the run starts: what it trains under
    try:
        start = time.perf_counter()
        with open(folder / "train.log", "w") as log:
            # SB3_LOGDIR: SB3 logger's folder, where the ProgressCSV callback writes progress.csv
            result = subprocess.run(
                command, stdout=log, stderr=subprocess.STDOUT, env={**os.environ, "SB3_LOGDIR": str(folder)}
            )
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


def run(args: argparse.Namespace) -> None:
    """Enqueue the grid (once per run: a run already in the study is not added again) and, with workers, run it."""
    from sb3_softconstraint.tools.benchmark import worker
    from sb3_softconstraint.tools.benchmark.grid import Grid, storage_url

    if args.max_runs is not None and args.max_runs < 0:
        raise ValueError(f"--max-runs {args.max_runs}: give 0 or more runs")
    out = Path(args.out)
    specs = build_specs(args)
    workers = args.workers if args.workers is not None else (0 if args.storage else 2)
    out.mkdir(parents=True, exist_ok=True)
    grid = Grid(storage_url(args), args.study, create=True, heartbeat_interval=args.heartbeat_interval,
                grace_period=args.grace_period, max_retry=args.max_retry)  # fmt: skip
    command = shlex.join(["sb3-softcon", "benchmark", *sys.argv[1:]])
    if args.storage:  # the study is the record every machine sees: every coordinating command on it
        commands = grid.study.user_attrs.get("commands", [])
        if command not in commands:
            grid.study.set_user_attr("commands", [*commands, command])
    # and the folder, which is what gets committed (a database is not), with paths under here made relative
    _record_invocation(out, specs, command.replace(f"{Path.cwd()}{os.sep}", ""))
    protocol = {"eval_freq": args.eval_freq or max(args.budget // 20, 1), "eval_episodes": args.eval_episodes,
                "final_episodes": args.final_episodes}  # fmt: skip
    queued = grid.enqueue(specs, protocol, retry_failed=args.retry_failed)
    print(f"{len(queued)} runs queued in {grid.study_name!r}; {len(specs) - len(queued)} of this grid were there already",
          flush=True)  # fmt: skip
    if workers:
        worker.work(grid, out, workers, _StartWindow(args.max_runs, args.no_start_after))
