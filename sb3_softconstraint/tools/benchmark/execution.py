"""Training and evaluating one run of a benchmark grid in its folder, safe against a second process and a kill.

Each run is ``python -m sb3_softconstraint.zoo.train`` (rl-zoo3's experiment manager with our hyperparameters) in its
own folder ``<out>/runs/<run id>/`` with the zoo's logs (``evaluations.npz``, monitor files, model, VecNormalize
statistics). Its final policy is then evaluated over ``final_episodes`` episodes (deterministic, the original dense
reward) into ``final_eval.json``, which marks the run as finished.

* **One process per run folder**: a run is trained under an exclusive ``flock`` on ``<out>/runs/<run id>.lock``, and
  the training process inherits the lock, so the folder counts as live while either of them lives. Nothing else
  decides it (a pid in ``running.json`` can be a reused one).
* **The training process dies with its worker**: it has its own process group, to which :meth:`TrainingProcesses.stop`
  forwards the worker's SIGTERM or SIGINT, and on Linux the kernel kills it when its worker dies (``PR_SET_PDEATHSIG``).
* **Markers are atomic**: ``final_eval.json`` is written to a temporary file, synced and renamed into place; one that
  does not read as a JSON object (a disk that filled up, a copy cut short) is taken as "not finished" and the run is
  trained again.
"""

from __future__ import annotations

import contextlib
import ctypes
import functools
import json
import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import IO, Any

import numpy as np

from sb3_softconstraint.common.versions import installed_versions
from sb3_softconstraint.tools.benchmark.spec import RunSpec, final_eval_path, zoo_run_folder

try:
    import fcntl
except ImportError:  # Windows: only the pid in running.json guards a run
    fcntl = None  # type: ignore[assignment]

#: test hook: set to N seconds, every run is ``standin.py`` (a deterministic writer of zoo-like logs taking N seconds)
#: instead of rl-zoo3's training, and its final evaluation reads what the stand-in wrote. For the harness's own tests.
STANDIN_ENV = "SB3_SOFTCON_BENCHMARK_STANDIN"
#: packages whose installed versions each run's ``final_eval.json`` keeps: the physics and the learning code
RECORDED_PACKAGES = ("mujoco", "gymnasium", "torch", "numpy", "stable-baselines3", "sb3-contrib", "rl-zoo3")
#: written into a run's folder while a process works on it: {"pid": ...}
OWNER_FILE = "running.json"


class RunInProgress(RuntimeError):
    """The run's folder belongs to a live process (another worker or ``benchmark run`` on the same ``--out``)."""


class Stopped(RuntimeError):
    """The run's training process was stopped by a signal forwarded from its worker (:meth:`TrainingProcesses.stop`)."""


# ---------------------------------------------------------------------------- files
def write_atomically(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a reader sees the old file or the whole new one, never a part: a temporary
    file beside it, synced to disk, renamed over it."""
    temporary = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    with open(temporary, "w") as file:
        file.write(text)
        file.flush()
        os.fsync(file.fileno())
    os.replace(temporary, path)
    with contextlib.suppress(OSError):  # the rename itself on disk; not every platform opens folders
        folder = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)


def finished_record(marker: Path) -> dict[str, Any] | None:
    """The record in a run's ``final_eval.json``, or None if there is none or it does not read as a JSON object (a
    truncated or corrupt file: the run counts as not finished)."""
    try:
        record = json.loads(marker.read_text())
    except (FileNotFoundError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    return record if isinstance(record, dict) else None


# ---------------------------------------------------------------------------- the training process
def _params_args(params: dict[str, Any]) -> list[str]:
    return ["-params", *(f"{key}:{json.dumps(value) if isinstance(value, str) else value}" for key, value in params.items())]


def train_command(spec: RunSpec, folder: Path, eval_freq: int, eval_episodes: int) -> list[str]:
    """The command that trains ``spec`` into ``folder`` (the stand-in's with :data:`STANDIN_ENV` set)."""
    standin = os.environ.get(STANDIN_ENV)
    trainer = [str(Path(__file__).with_name("standin.py"))] if standin else ["-m", "sb3_softconstraint.zoo.train"]
    command = [
        sys.executable, *trainer, "--algo", spec.algo, "--env", spec.env,
        "--seed", str(spec.seed), "-n", str(spec.budget), "-f", str(folder), "--eval-freq", str(eval_freq),
        "--eval-episodes", str(eval_episodes), "--num-threads", "1",
    ]  # fmt: skip
    return command + (_params_args(spec.params) if spec.params else [])


_PR_SET_PDEATHSIG = 1
_LIBC = ctypes.CDLL(None, use_errno=True) if sys.platform.startswith("linux") else None


def _die_with_parent(parent: int) -> None:
    """In the child before ``exec``: the kernel sends it SIGKILL when its parent dies; a parent already gone ends it."""
    _LIBC.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:
        os._exit(1)


class TrainingProcesses:
    """The training processes one worker runs, so that a signal to the worker reaches them (:meth:`stop`)."""

    def __init__(self) -> None:
        self.children: set[subprocess.Popen] = set()
        self.stopped = threading.Event()
        self.signal: int | None = None
        self._lock = threading.Lock()

    def stop(self, signum: int) -> None:
        """Stop every training process: forward ``signum`` to its process group; none starts afterwards."""
        self.signal = signum
        self.stopped.set()
        with self._lock:
            children = list(self.children)
        for child in children:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(child.pid, signum)

    @contextlib.contextmanager
    def watching(self, child: subprocess.Popen) -> Iterator[None]:
        with self._lock:
            self.children.add(child)
        try:
            if self.stopped.is_set():  # the signal came while it started
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(child.pid, self.signal or signal.SIGTERM)
            yield
        finally:
            with self._lock:
                self.children.discard(child)


def run_child(command: list[str], *, stdout: IO, keep_fds: tuple[int, ...], processes: TrainingProcesses,
              environment: dict[str, str] | None = None) -> Any:  # fmt: skip
    """Run ``command`` to its end in a process group of its own, with ``stdout`` (and stderr) into ``stdout``, the
    file descriptors ``keep_fds`` inherited (the run's lock) and ``environment`` added to this process's; returns the
    finished process (its ``returncode``).

    :raises Stopped: the worker was stopped and the process did not finish (or never started)
    """
    if processes.stopped.is_set():
        raise Stopped("the worker is stopping: not started")
    preexec = functools.partial(_die_with_parent, os.getpid()) if _LIBC is not None else None
    child = subprocess.Popen(command, stdout=stdout, stderr=subprocess.STDOUT, env={**os.environ, **(environment or {})},
                             start_new_session=True, pass_fds=keep_fds, preexec_fn=preexec)  # fmt: skip
    with processes.watching(child):
        child.wait()
    if child.returncode != 0 and processes.stopped.is_set():
        raise Stopped(f"training stopped by signal {processes.signal} forwarded from its worker")
    return child


# ---------------------------------------------------------------------------- evaluation and progress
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


def package_versions() -> dict[str, str]:
    return installed_versions(RECORDED_PACKAGES)


# ---------------------------------------------------------------------------- one run
def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # exists, owned by someone else
        return True
    return True


@contextlib.contextmanager
def _exclusive(lock_path: Path) -> Iterator[IO | None]:
    """Hold an exclusive ``flock`` on ``lock_path`` for the block (yields the open lock file, or None without
    ``fcntl``); raises :class:`RunInProgress` if another holder has it.

    The kernel drops the lock when the last process holding the file open dies, so a killed invocation leaves no
    stale claim. The file is removed on release; a process that opened it just before is told apart by its inode
    and tries again.
    """
    if fcntl is None:
        yield None
        return
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    while True:
        handle = open(lock_path, "a")  # noqa: SIM115 (held across the yield, closed below)
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            handle.close()
            raise RunInProgress(f"{lock_path.stem} is locked by another invocation; left to it") from None
        try:
            current = os.stat(lock_path).st_ino == os.fstat(handle.fileno()).st_ino
        except FileNotFoundError:
            current = False
        if current:
            break
        handle.close()
    try:
        yield handle
    finally:
        lock_path.unlink(missing_ok=True)
        handle.close()


def execute(spec: RunSpec, out: Path, eval_freq: int, eval_episodes: int, final_episodes: int,
            processes: TrainingProcesses | None = None) -> dict[str, Any]:  # fmt: skip
    """Run one spec unless its ``final_eval.json`` holds a record; a half-written folder is wiped and rerun.

    A run is claimed with a lock on ``runs/<run_id>.lock`` held while it trains (by this process and its training
    process), so two invocations sharing ``--out`` never take or wipe each other's runs, even when started in the
    same instant.

    :param processes: the worker's training processes, which its signals reach; default: a set of this call's own
    :raises RunInProgress: another live process holds the run's lock
    :raises Stopped: ``processes`` were stopped before the run finished
    """
    marker = final_eval_path(out, spec)
    record = finished_record(marker)
    if record is not None:
        return record
    with _exclusive(out / "runs" / f"{spec.run_id}.lock") as lock:
        record = finished_record(marker)  # finished while we looked
        if record is not None:
            return record
        keep_fds = () if lock is None else (lock.fileno(),)
        return _execute_claimed(spec, marker.parent, eval_freq, eval_episodes, final_episodes, keep_fds,
                                processes or TrainingProcesses())  # fmt: skip


def _execute_claimed(spec: RunSpec, folder: Path, eval_freq: int, eval_episodes: int, final_episodes: int,
                     keep_fds: tuple[int, ...], processes: TrainingProcesses) -> dict[str, Any]:  # fmt: skip
    owner = folder / OWNER_FILE
    if fcntl is None and owner.exists():  # no lock to go by: the pid is all there is
        pid = int(json.loads(owner.read_text())["pid"])
        if pid != os.getpid() and _alive(pid):
            raise RunInProgress(f"{spec.run_id} is being run by process {pid}; left to it")
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    write_atomically(owner, json.dumps({"pid": os.getpid()}) + "\n")
    command = train_command(spec, folder, eval_freq, eval_episodes)
    # quoted: pastes back into a shell; "python" for this interpreter's path, which names the machine
    write_atomically(folder / "command.txt", shlex.join(["python", *command[1:]]) + "\n")
    versions = package_versions()  # read as the run starts: what it trains under
    try:
        start = time.perf_counter()
        with open(folder / "train.log", "w") as log:
            # SB3_LOGDIR: the SB3 logger's folder, where the ProgressCSV callback of the hyperparameters writes
            result = run_child(command, stdout=log, keep_fds=keep_fds, processes=processes,
                               environment={"SB3_LOGDIR": str(folder)})  # fmt: skip
        wall = time.perf_counter() - start
        if result.returncode != 0:
            raise RuntimeError(f"{spec.run_id} failed (exit {result.returncode}); see {folder / 'train.log'}")
        evaluation = final_evaluation(spec, zoo_run_folder(folder, spec), final_episodes)
        record = {**asdict(spec), "run_id": spec.run_id, "train_wall_s": wall, "steps_per_s": spec.budget / wall,
                  "final_episodes": final_episodes, "final_mean": evaluation["mean"], "final_std": evaluation["std"],
                  "final_returns": evaluation["returns"], "versions": versions}  # fmt: skip
        write_atomically(folder / "final_eval.json", json.dumps(record, indent=2) + "\n")
    finally:  # finished or failed, the folder is nobody's now: a failed one is rerun by the next invocation
        owner.unlink(missing_ok=True)
    return record
