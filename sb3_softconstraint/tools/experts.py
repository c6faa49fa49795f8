"""Train PPO experts on the dense reward and record (imperfect) demonstrations from their checkpoints.

Paper Sec. 5.1 (Jing et al., AAAI 2020): each task's demonstrator is a policy trained with PPO on the original
dense reward; the *imperfect* demonstration is one trajectory of an intermediate checkpoint whose return is close
to Table 1's "Demo" row, the *expert* demonstrations come from the final policy.

Three sub-commands::

    # train in the background; checkpoints (model + VecNormalize statistics) and their deterministic evaluation
    # returns go to runs/experts/<env>/seed<seed>/ (checkpoints.csv is appended as training goes)
    sb3-softcon experts train --env InvertedDoublePendulum-v5 --seed 0

    # pick the checkpoint closest to the paper's Demo value and write demos/<env>/
    sb3-softcon experts record --env InvertedDoublePendulum-v5 --seed 0

    # add the arrays' sha256 to demos/<env>/manifest.json, and this CPU as the recording one if the files replay
    # bit for bit here (for manifests written before record wrote both)
    sb3-softcon experts stamp --env InvertedDoublePendulum-v5

``train --resume`` continues a run from its last checkpoint (also to mark an interrupted run finished at it);
``train --hyperparams mujoco-defaults`` uses rl-zoo3's MuJoCo defaults instead of the tuned entry
(``zoo-mujoco-policy``: the same with the policy of its tuned MuJoCo entries). ``record``
can force the checkpoints (``--checkpoint-step``, ``--expert-step``, ``--min-step``) and take the expert from
another run (``--expert-run-dir``); the manifest says which rule chose each file.

Evaluation and recording share :func:`~sb3_softconstraint.common.rollout.rollout`: an un-vectorised env (the task wrapped in
:class:`~sb3_softconstraint.envs.SparseReward`, so the sparse return is recorded beside the dense one; the dynamics
are the task's) reset with an explicit seed, a deterministic policy fed observations normalised with the checkpoint's
frozen VecNormalize statistics, and the raw observations / executed (clipped) actions / dense rewards stored. A
trajectory is therefore reproduced exactly by replaying its policy with its seed, which is what the manifest records,
on a CPU like the one that recorded it (``recorded_on_cpu``, see :func:`~sb3_softconstraint.common.versions.cpu_model`)
with the recorded package versions. Other CPUs round some float kernels differently and the chaotic tasks amplify
that: their replays follow the file for the first steps only (``demos/README.md``).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import hashlib
import json
import platform
import shutil
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_softconstraint.common.demos import Demonstrations
from sb3_softconstraint.common.policies import load_policy, with_observation_prefix
from sb3_softconstraint.common.rollout import Rollout, evaluate, make_eval_env, rollout
from sb3_softconstraint.common.versions import cpu_model, installed_versions
from sb3_softconstraint.paper import DEMO_RETURNS
from sb3_softconstraint.shipped import DEMO_KINDS

__all__ = [
    "EXPERT_HYPERPARAMS",
    "MUJOCO_DEFAULTS",
    "HYPERPARAM_PRESETS",
    "LinearDecay",
    "TIANSHOU_MUJOCO",
    "CheckpointEvaluator",
    "array_digests",
    "checkpoint_schedule",
    "exact_replay_differences",
    "load_demo_policy",
    "read_checkpoints",
    "main",
]

_ZOO_MUJOCO_POLICY = dict(
    log_std_init=-2, ortho_init=False, activation_fn=torch.nn.ReLU, net_arch=dict(pi=[256, 256], vf=[256, 256])
)

#: the MuJoCo defaults with the policy of the zoo's tuned MuJoCo entries (ReLU, 256x256, log_std_init=-2).
#: ``train --hyperparams zoo-mujoco-policy``.
ZOO_MUJOCO_POLICY_DEFAULTS: dict[str, Any] = dict(
    zoo_entry="mujoco-defaults with the tuned MuJoCo entries' policy_kwargs",
    n_envs=1,
    n_timesteps=1_000_000,
    policy_kwargs=_ZOO_MUJOCO_POLICY,
)


#: rl-zoo3's MuJoCo defaults (the ``&mujoco-defaults`` anchor of its Ant-v4 entry, which its commented-out Hopper-v4
#: and Walker2d-v4 entries reuse): SB3's PPO defaults with normalisation. ``train --hyperparams mujoco-defaults``.
MUJOCO_DEFAULTS: dict[str, Any] = dict(zoo_entry="mujoco-defaults (Ant-v4 anchor)", n_envs=1, n_timesteps=1_000_000)

#: Tianshou's PPO MuJoCo benchmark settings (``examples/mujoco/mujoco_ppo.py``: 8 envs, 2048 steps per update, 10
#: epochs of batch 64, lr 3e-4 decayed linearly to 0, vf_coef 0.25, no advantage normalisation, 64x64 tanh with
#: orthogonal init, initial log std -0.5, observation and reward normalisation), which averaged 3258 on Ant-v3 at
#: ~1M steps over 10 seeds. SB3's PPO does not recompute advantages between epochs as Tianshou does.
#: ``train --hyperparams tianshou-mujoco``; the learning rate decays to 0 at ``--total-timesteps``.
TIANSHOU_MUJOCO: dict[str, Any] = dict(
    zoo_entry="Tianshou mujoco_ppo.py defaults",
    n_envs=8,
    n_timesteps=3_000_000,
    n_steps=256,
    batch_size=64,
    n_epochs=10,
    learning_rate="lin_3e-4",
    gamma=0.99,
    gae_lambda=0.95,
    clip_range=0.2,
    ent_coef=0.0,
    vf_coef=0.25,
    max_grad_norm=0.5,
    normalize_advantage=False,
    policy_kwargs=dict(log_std_init=-0.5),
)

#: PPO hyperparameters, copied from rl-zoo3 2.9.2's ``hyperparams/ppo.yml``; v5 ids are not in it, so the entry of
#: the closest id is used (named in ``zoo_entry``).
EXPERT_HYPERPARAMS: dict[str, dict[str, Any]] = {
    "InvertedDoublePendulum-v5": dict(
        zoo_entry="InvertedDoublePendulum-v2",
        n_envs=1,
        n_timesteps=1_000_000,
        batch_size=512,
        n_steps=128,
        gamma=0.98,
        learning_rate=0.000155454,
        ent_coef=1.05057e-06,
        clip_range=0.4,
        n_epochs=10,
        gae_lambda=0.8,
        max_grad_norm=0.5,
        vf_coef=0.695929,
    ),
    "MountainCarContinuous-v0": dict(
        zoo_entry="MountainCarContinuous-v0",
        n_envs=1,
        n_timesteps=20_000,
        batch_size=256,
        n_steps=8,
        gamma=0.9999,
        learning_rate=7.77e-05,
        ent_coef=0.00429,
        clip_range=0.1,
        n_epochs=10,
        gae_lambda=0.9,
        max_grad_norm=5,
        vf_coef=0.19,
        use_sde=True,
        policy_kwargs=dict(log_std_init=-3.29, ortho_init=False),
    ),
    "Hopper-v5": dict(
        zoo_entry="Hopper-v4",
        n_envs=1,
        n_timesteps=1_000_000,
        batch_size=32,
        n_steps=512,
        gamma=0.999,
        learning_rate=9.80828e-05,
        ent_coef=0.00229519,
        clip_range=0.2,
        n_epochs=5,
        gae_lambda=0.99,
        max_grad_norm=0.7,
        vf_coef=0.835671,
        policy_kwargs=_ZOO_MUJOCO_POLICY,
    ),
    "HalfCheetah-v5": dict(
        zoo_entry="HalfCheetah-v4",
        n_envs=1,
        n_timesteps=1_000_000,
        batch_size=64,
        n_steps=512,
        gamma=0.98,
        learning_rate=2.0633e-05,
        ent_coef=0.000401762,
        clip_range=0.1,
        n_epochs=20,
        gae_lambda=0.92,
        max_grad_norm=0.8,
        vf_coef=0.58096,
        policy_kwargs=_ZOO_MUJOCO_POLICY,
    ),
    "Walker2d-v5": dict(
        zoo_entry="Walker2d-v4",
        n_envs=1,
        n_timesteps=1_000_000,
        batch_size=32,
        n_steps=512,
        gamma=0.99,
        learning_rate=5.05041e-05,
        ent_coef=0.000585045,
        clip_range=0.1,
        n_epochs=20,
        gae_lambda=0.95,
        max_grad_norm=1,
        vf_coef=0.871923,
    ),
    # rl-zoo3's Ant-v4 entry is the MuJoCo default (SB3's PPO defaults with normalisation): on Ant-v5 it reached at
    # most 837 in 1M steps, and the zoo's tuned Ant entry (AntBulletEnv-v0: gSDE, 16 envs) fell to 9-step episodes by
    # 150k (with the default initial action std of 1 the control cost exceeds the healthy reward, so ending the
    # episode pays). The MuJoCo default with the tuned entries' policy (ZOO_MUJOCO_POLICY_DEFAULTS) peaked at 1724
    # and Tianshou's settings (TIANSHOU_MUJOCO) at 1271-1652 over four seeds, their fast gaits ending episodes by
    # bouncing the torso above 1.0. This entry is Tianshou's settings with the policy and value function reading
    # only the first 27 observation entries (positions and velocities, Ant-v4's default observation) and not the 78
    # contact forces: 2291 by 400k steps (results/ant_expert_attempts).
    "Ant-v5": {
        **with_observation_prefix(TIANSHOU_MUJOCO, 27),
        "zoo_entry": "Tianshou mujoco_ppo.py defaults, policy reading the first 27 observation entries",
        "n_timesteps": 1_000_000,
    },
}

#: ``train --hyperparams`` presets other than the task's own ("tuned") entry
HYPERPARAM_PRESETS: dict[str, dict[str, Any]] = {
    "mujoco-defaults": MUJOCO_DEFAULTS,
    "zoo-mujoco-policy": ZOO_MUJOCO_POLICY_DEFAULTS,
    "tianshou-mujoco": TIANSHOU_MUJOCO,
}

#: Episode seeds: checkpoint evaluation / imperfect candidates use EVAL_SEED + i, the many-pairs sets their own range
EVAL_SEED = 10_000
MANY_SEED = 20_000
EXPERT_SEED = 30_000
CHECKPOINT_CSV = "checkpoints.csv"
_CSV_FIELDS = [
    "step",
    "mean_return",
    "std_return",
    "min_return",
    "max_return",
    "mean_length",
    "n_episodes",
    "wall_s",
    "mean_sparse_return",
]


@dataclasses.dataclass(frozen=True)
class LinearDecay:
    """Learning rate ``initial * progress_remaining`` (rl-zoo3's ``lin_<value>`` schedule).

    SB3's ``LinearSchedule(initial, 0.0, 1.0)`` is the same but only exists from SB3 2.7 (setup.cfg allows 2.4), and
    rl-zoo3's ``linear_schedule`` is in the optional ``zoo`` extra.
    """

    initial: float

    def __call__(self, progress_remaining: float) -> float:
        return self.initial * progress_remaining


def _ppo_kwargs(params: dict[str, Any]) -> dict[str, Any]:
    """Constructor keyword arguments of PPO from a zoo entry (without the zoo-only keys; ``lin_<x>`` schedules built)."""
    kwargs = {k: v for k, v in params.items() if k not in ("zoo_entry", "n_envs", "n_timesteps")}
    for key in ("learning_rate", "clip_range"):
        value = kwargs.get(key)
        if isinstance(value, str):
            if not value.startswith("lin_"):
                raise ValueError(f"{key}={value!r}: a schedule must be written lin_<initial value>, e.g. lin_3e-4")
            kwargs[key] = LinearDecay(float(value[len("lin_") :]))
    return kwargs


def _to_json(obj: Any) -> str:
    """JSON text of ``obj``; classes in hyperparameters (``activation_fn``) are written as their qualified name."""
    return json.dumps(obj, indent=2, default=lambda o: f"{o.__module__}.{o.__qualname__}" if isinstance(o, type) else str(o))


def checkpoint_schedule(total_timesteps: int, early_until: int, early_freq: int, freq: int) -> list[int]:
    """Steps at which checkpoints are taken: every ``early_freq`` steps up to ``early_until``, then every ``freq``.

    :param total_timesteps: training budget; it is always the last checkpoint
    :param early_until: end of the densely checkpointed phase (returns change fast early in training)
    :param early_freq: checkpoint period during the early phase
    :param freq: checkpoint period afterwards
    :return: sorted, unique checkpoint steps
    """
    steps = set(range(early_freq, min(early_until, total_timesteps) + 1, early_freq))
    steps |= set(range(early_until + freq, total_timesteps + 1, freq))
    steps.add(total_timesteps)
    return sorted(s for s in steps if s > 0)


class CheckpointEvaluator(BaseCallback):
    """Save the model and its VecNormalize statistics at given steps and evaluate each checkpoint deterministically.

    Each evaluation appends one row to ``<save_dir>/checkpoints.csv`` as soon as it is done, so a running training
    can be inspected (and a demo recorded) before it ends.

    :param save_dir: folder of the checkpoints ``ckpt_<step>.zip`` / ``ckpt_<step>_vecnormalize.pkl``
    :param steps: checkpoint steps (see :func:`checkpoint_schedule`)
    :param env_id: Gymnasium id of the evaluation env
    :param n_eval_episodes: deterministic episodes per checkpoint, seeded ``EVAL_SEED + i``
    :param verbose: 1 prints one line per checkpoint
    """

    def __init__(self, save_dir: Path, steps: Sequence[int], env_id: str, n_eval_episodes: int = 5, verbose: int = 1):
        super().__init__(verbose)
        self.save_dir = Path(save_dir)
        self.pending = sorted(steps)
        self.n_eval_episodes = n_eval_episodes
        self.eval_env = make_eval_env(env_id)
        self.start_time = time.time()

    def _on_training_start(self) -> None:
        self.pending = [s for s in self.pending if s > self.num_timesteps]

    def _on_step(self) -> bool:
        if self.pending and self.num_timesteps >= self.pending[0]:
            while self.pending and self.num_timesteps >= self.pending[0]:
                self.pending.pop(0)
            self.checkpoint()
        return True

    def checkpoint(self) -> None:
        """Save and evaluate the current policy (called at each scheduled step)."""
        step = self.num_timesteps
        self.model.save(self.save_dir / f"ckpt_{step}.zip")
        vec_normalize = self.model.get_vec_normalize_env()
        if vec_normalize is not None:
            vec_normalize.save(str(self.save_dir / f"ckpt_{step}_vecnormalize.pkl"))
        # normalize_obs() does not update the statistics, so evaluation sees exactly the saved ones
        episodes = evaluate(self.model, vec_normalize, self.eval_env, [EVAL_SEED + i for i in range(self.n_eval_episodes)])
        returns = np.array([e.episode_return for e in episodes])
        row = dict(
            step=step,
            mean_return=float(returns.mean()),
            std_return=float(returns.std()),
            min_return=float(returns.min()),
            max_return=float(returns.max()),
            mean_length=float(np.mean([len(e) for e in episodes])),
            n_episodes=len(episodes),
            wall_s=round(time.time() - self.start_time, 1),
            mean_sparse_return=float(np.mean([e.sparse_return for e in episodes]))
            if episodes[0].sparse_rews is not None
            else "",
        )
        csv_path = self.save_dir / CHECKPOINT_CSV
        new_file = not csv_path.exists()
        fields = _CSV_FIELDS
        if not new_file:  # a resumed run keeps the columns it started with
            with open(csv_path) as file:
                fields = next(csv.reader(file))
        with open(csv_path, "a", newline="") as file:
            writer = csv.DictWriter(file, fieldnames=fields, extrasaction="ignore")
            if new_file:
                writer.writeheader()
            writer.writerow(row)
        self.logger.record("eval/checkpoint_mean_return", row["mean_return"])
        if self.verbose:
            print(f"checkpoint {step}: return {row['mean_return']:.2f} +- {row['std_return']:.2f}", flush=True)


def read_checkpoints(run_dir: Path) -> list[dict[str, float]]:
    """Rows of ``checkpoints.csv`` (one per evaluated checkpoint, last row per step wins after a resume)."""
    with open(run_dir / CHECKPOINT_CSV) as file:
        rows = {int(float(r["step"])): {k: float(v) for k, v in r.items() if v != ""} for r in csv.DictReader(file)}
    return [rows[s] for s in sorted(rows)]


def default_run_dir(env_id: str, seed: int) -> Path:
    return Path("runs") / "experts" / env_id / f"seed{seed}"


def train(args: argparse.Namespace) -> None:
    """Train (or resume) a PPO expert on the dense reward with periodic evaluated checkpoints."""
    torch.set_num_threads(1)
    env_id = args.env
    params = EXPERT_HYPERPARAMS[env_id] if args.hyperparams == "tuned" else HYPERPARAM_PRESETS[args.hyperparams]
    if args.gamma is not None:
        if args.resume:
            raise ValueError("--gamma only applies to a new run: a resumed run keeps the discount it was trained with")
        params = {**params, "gamma": args.gamma}
    if args.policy_obs_dims is not None:
        if args.resume:
            raise ValueError("--policy-obs-dims only applies to a new run: a resumed run keeps its policy's inputs")
        params = with_observation_prefix(params, args.policy_obs_dims)
    total = args.total_timesteps or params["n_timesteps"]
    run_dir = Path(args.run_dir) if args.run_dir else default_run_dir(env_id, args.seed)
    run_dir.mkdir(parents=True, exist_ok=True)
    venv = make_vec_env(env_id, n_envs=params["n_envs"], seed=args.seed)
    done_steps = [int(r["step"]) for r in read_checkpoints(run_dir)] if (run_dir / CHECKPOINT_CSV).exists() else []
    if done_steps and args.resume:
        last = max(done_steps)
        venv = VecNormalize.load(str(run_dir / f"ckpt_{last}_vecnormalize.pkl"), venv)
        model = PPO.load(run_dir / f"ckpt_{last}.zip", env=venv, device="cpu")
        print(f"resuming from step {last}", flush=True)
    else:
        if done_steps:
            raise FileExistsError(f"{run_dir} already holds checkpoints: pass --resume or another --run-dir")
        venv = VecNormalize(venv, gamma=params.get("gamma", 0.99))
        model = PPO("MlpPolicy", venv, seed=args.seed, device="cpu", verbose=0, **_ppo_kwargs(params))
    config_path = run_dir / "config.json"
    previous = json.loads(config_path.read_text()) if done_steps and config_path.exists() else {}
    config = dict(
        env=env_id,
        seed=args.seed,
        total_timesteps=total,
        hyperparams=params,
        # a resumed run lists every command that trained it, in order
        commands=[*_training_commands(previous), args.command_line],
        versions=package_versions(),
    )
    config_path.write_text(_to_json(config))
    steps = checkpoint_schedule(total, args.early_until, args.early_freq, args.freq)
    callback = CheckpointEvaluator(run_dir, steps, env_id, n_eval_episodes=args.n_eval_episodes)
    model.learn(total - model.num_timesteps, callback=callback, reset_num_timesteps=False)
    (run_dir / "FINISHED").write_text(f"{model.num_timesteps}\n")


def _training_commands(config: dict[str, Any]) -> list[str]:
    return list(config.get("commands", [config["command"]] if "command" in config else []))


def package_versions() -> dict[str, str]:
    """What a demo was recorded under; the keys are the manifests' (module names, not distribution names)."""
    installed = installed_versions(["stable-baselines3", "gymnasium", "mujoco", "torch", "numpy"])
    return {"python": platform.python_version(), **{name.replace("-", "_"): version for name, version in installed.items()}}


def _to_demos(episodes: Sequence[Rollout]) -> Demonstrations:
    starts = np.concatenate([np.arange(len(e)) == 0 for e in episodes])
    return Demonstrations(
        obs=np.concatenate([e.obs for e in episodes]),
        acts=np.concatenate([e.acts for e in episodes]),
        episode_starts=starts,
        rews=np.concatenate([e.rews for e in episodes]),
    )


def _record_pairs(model: PPO, normalizer: VecNormalize | None, env: gym.Env, first_seed: int, n_pairs: int) -> list[Rollout]:
    """Whole episodes (seeds ``first_seed``, ``first_seed + 1``, ...) until at least ``n_pairs`` pairs are recorded."""
    episodes: list[Rollout] = []
    while sum(len(e) for e in episodes) < n_pairs:
        episodes.append(rollout(model, normalizer, env, first_seed + len(episodes)))
    return episodes


def _episode_summary(episodes: Sequence[Rollout]) -> dict[str, Any]:
    returns = [e.episode_return for e in episodes]
    sparse = {} if episodes[0].sparse_rews is None else dict(sparse_returns=[e.sparse_return for e in episodes])
    return dict(
        **sparse,
        n_pairs=int(sum(len(e) for e in episodes)),
        n_episodes=len(episodes),
        seeds=[e.seed for e in episodes],
        returns=returns,
        lengths=[len(e) for e in episodes],
        mean_return=float(np.mean(returns)),
        std_return=float(np.std(returns)),
    )


def _copy_policy(run_dir: Path, step: int, out_dir: Path, name: str) -> dict[str, str | None]:
    model = out_dir / f"{name}_policy.zip"
    shutil.copyfile(run_dir / f"ckpt_{step}.zip", model)
    stats_src = run_dir / f"ckpt_{step}_vecnormalize.pkl"
    stats = None
    if stats_src.exists():
        stats = out_dir / f"{name}_vecnormalize.pkl"
        shutil.copyfile(stats_src, stats)
    return dict(model=model.name, vecnormalize=stats.name if stats else None)


def array_digests(path: str | Path) -> dict[str, str]:
    """The sha256 of each array of a demonstrations archive (over its dtype, shape and bytes), keyed by array name."""
    digests = {}
    with np.load(path, allow_pickle=False) as archive:
        for name in sorted(archive.files):
            array = np.ascontiguousarray(archive[name])
            digest = hashlib.sha256(f"{array.dtype.str}{array.shape}".encode())
            digest.update(array.tobytes())
            digests[name] = digest.hexdigest()
    return digests


def load_demo_policy(folder: str | Path, manifest: dict[str, Any], name: str) -> tuple[PPO, VecNormalize | None]:
    """The policy that recorded file ``name`` of a task folder's manifest: its own, or for ``imperfect_many`` (which
    lists none) the imperfect one, recorded from the same checkpoint.

    :param folder: the task folder (``demos/<env>``) holding the policy files
    :param manifest: its ``manifest.json``
    :param name: ``"imperfect"``, ``"imperfect_many"`` or ``"expert"``
    :raises FileNotFoundError: the policy files are absent (an installed wheel carries the demos, not the policies)
    """
    entry, folder = manifest[name], Path(folder)
    if "policy" in entry:
        policy = entry["policy"]
    elif entry.get("checkpoint_step") == manifest["imperfect"]["checkpoint_step"]:
        policy = manifest["imperfect"]["policy"]
    else:
        raise ValueError(f"the manifest names no policy for {name!r}")
    stats = policy["vecnormalize"]
    paths = [folder / policy["model"], *([folder / stats] if stats else [])]
    missing = [str(path) for path in paths if not path.is_file()]
    if missing:
        raise FileNotFoundError(f"demonstrator policy files missing: {missing} (they are in the checkout and the sdist)")
    return load_policy(paths[0], paths[1] if stats else None, manifest["env"])


def exact_replay_differences(folder: str | Path, manifest: dict[str, Any], name: str) -> list[str]:
    """How a replay of the first episode of file ``name`` differs from the file and the manifest; empty when it is
    the same bit for bit (length, stored obs / acts / rews, dense and sparse return)."""
    entry, folder = manifest[name], Path(folder)
    model, normalizer = load_demo_policy(folder, manifest, name)
    episode = rollout(model, normalizer, make_eval_env(manifest["env"]), entry["seeds"][0])
    n_steps = entry["lengths"][0]
    demos = Demonstrations.load(folder / entry["file"])
    differences = [] if len(episode) == n_steps else [f"{len(episode)} steps, not {n_steps}"]
    for key in ("obs", "acts", "rews"):
        stored = getattr(demos, key)[:n_steps]
        replayed = getattr(episode, key)[:n_steps].astype(stored.dtype)
        common = min(len(stored), len(replayed))
        unequal = np.flatnonzero((stored[:common] != replayed[:common]).reshape(common, -1).any(axis=1))
        if len(unequal):
            differences.append(f"{key} differ from step {unequal[0]}")
    if episode.episode_return != entry["returns"][0]:
        differences.append(f"return {episode.episode_return!r}, not {entry['returns'][0]!r}")
    if "sparse_returns" in entry and episode.sparse_return != entry["sparse_returns"][0]:
        differences.append(f"sparse return {episode.sparse_return!r}, not {entry['sparse_returns'][0]!r}")
    return differences


def _insert_after(mapping: dict[str, Any], after: str, key: str, value: Any) -> dict[str, Any]:
    """``mapping`` with ``key`` set to ``value``, placed after ``after`` when it is new (the manifests' key order)."""
    if key in mapping or after not in mapping:
        return {**mapping, key: value}
    items = list(mapping.items())
    at = [k for k, _ in items].index(after) + 1
    return dict([*items[:at], (key, value), *items[at:]])


def stamp(args: argparse.Namespace) -> None:
    """Add to ``demos/<env>/manifest.json`` what ``record`` now writes: each file's array digests, and the recording
    CPU, which is set to this machine's only when every file's first episode replays here bit for bit with the
    recorded package versions (left unknown, ``null``, otherwise). Numbers already in the manifest are not changed."""
    torch.set_num_threads(1)
    folder = Path(args.out_dir) if args.out_dir else Path("demos") / args.env
    path = folder / "manifest.json"
    manifest = json.loads(path.read_text())
    names = [name for name in DEMO_KINDS if name in manifest]
    for name in names:
        digests = array_digests(folder / manifest[name]["file"])
        if manifest[name].get("sha256", digests) != digests:
            print(f"{name}: its arrays changed since they were stamped; the digests are replaced", flush=True)
        manifest[name]["sha256"] = digests
    differences = {name: exact_replay_differences(folder, manifest, name) for name in names}
    versions = package_versions()
    if manifest.get("versions") != versions:
        differences["versions"] = [f"recorded {manifest.get('versions')}, installed {versions}"]
    here, recorded = cpu_model(), manifest.get("recorded_on_cpu")
    found = "; ".join(f"{name}: {', '.join(lines)}" for name, lines in differences.items() if lines)
    if found:
        print(f"the replay on {here} is not bit-exact ({found}): the recording CPU stays {recorded or 'unknown'}")
        manifest = _insert_after(manifest, "versions", "recorded_on_cpu", recorded)
        if recorded is None:
            manifest = _insert_after(
                manifest,
                "recorded_on_cpu",
                "recorded_on_cpu_note",
                "unknown: not recorded when the files were written, and `sb3-softcon experts stamp` has not yet run on "
                "a CPU where every file replays bit for bit",
            )
    elif recorded not in (None, here):
        print(f"every file replays bit for bit on {here} too; the recording CPU stays {recorded}")
    else:
        print(f"every file replays bit for bit on {here}: recorded as the recording CPU")
        manifest = _insert_after(manifest, "versions", "recorded_on_cpu", here)
        if recorded is None:
            manifest = _insert_after(
                manifest,
                "recorded_on_cpu",
                "recorded_on_cpu_note",
                "stamped after recording (sb3-softcon experts stamp): the first episode of every file replayed bit for "
                "bit on this CPU with the recorded versions",
            )
    path.write_text(_to_json(manifest) + "\n")


def record(args: argparse.Namespace) -> None:
    """Write ``demos/<env>/``: imperfect demo(s) from the checkpoint closest to the Demo value, expert demos, manifest."""
    torch.set_num_threads(1)
    env_id = args.env
    run_dir = Path(args.run_dir) if args.run_dir else default_run_dir(env_id, args.seed)
    out_dir = Path(args.out_dir) if args.out_dir else Path("demos") / env_id
    out_dir.mkdir(parents=True, exist_ok=True)
    target = args.target if args.target is not None else DEMO_RETURNS[env_id]
    rows = read_checkpoints(run_dir)
    config = json.loads((run_dir / "config.json").read_text())
    finished = (run_dir / "FINISHED").exists()
    candidates = rows[:-1] if finished else rows  # the final policy is the expert, not an intermediate checkpoint
    candidates = [r for r in candidates if r["step"] >= args.min_step]
    if not candidates and args.checkpoint_step is None:
        raise ValueError(f"{run_dir} has no intermediate checkpoint at >= {args.min_step} steps to record from")
    if args.checkpoint_step is not None:
        forced = [r for r in rows if int(r["step"]) == args.checkpoint_step]
        if not forced:
            steps = ", ".join(str(int(r["step"])) for r in rows)
            raise ValueError(f"--checkpoint-step {args.checkpoint_step} is not a checkpoint of {run_dir}; it has {steps}")
        chosen = forced[0]
    else:
        chosen = min(candidates, key=lambda r: abs(r["mean_return"] - target))
    step = int(chosen["step"])
    env = make_eval_env(env_id)
    model, normalizer = load_policy(run_dir / f"ckpt_{step}.zip", run_dir / f"ckpt_{step}_vecnormalize.pkl", env_id)
    # the checkpoint's evaluation episodes plus further seeds are candidates; the one closest to the target is kept
    pool = evaluate(model, normalizer, env, [EVAL_SEED + i for i in range(args.n_candidates)])
    best = min(pool, key=lambda e: abs(e.episode_return - target))
    imperfect_digests = array_digests(_to_demos([best]).save(out_dir / "imperfect.npz"))
    how = "forced with --checkpoint-step" if args.checkpoint_step is not None else "closest to the Demo value"
    if args.min_step and args.checkpoint_step is None:
        how += f" among those at >= {args.min_step} steps"
    selection = (
        f"checkpoint: mean over its {int(chosen['n_episodes'])} evaluation episodes {how}; trajectory: of its episodes "
        f"with seeds {EVAL_SEED}..{EVAL_SEED + args.n_candidates - 1}, the one with the return closest to the Demo value"
    )
    manifest: dict[str, Any] = dict(
        env=env_id,
        paper_demo_return=target,
        training_seed=args.seed,
        training_commands=_training_commands(config),
        hyperparams=config["hyperparams"],
        record_command=args.command_line,
        versions=package_versions(),
        recorded_on_cpu=cpu_model(),
        replay="rollout(model, normalizer, make_sparse_env(env), seed): deterministic policy, obs normalised with the frozen "
        "VecNormalize statistics, raw obs / clipped actions / dense rewards recorded",
        imperfect=dict(
            file="imperfect.npz",
            checkpoint_step=step,
            checkpoint_eval_mean_return=chosen["mean_return"],
            checkpoint_eval_episodes=int(chosen["n_episodes"]),
            selection=selection,
            candidate_returns=[e.episode_return for e in pool],
            relative_error=abs(best.episode_return - target) / abs(target),
            policy=_copy_policy(run_dir, step, out_dir, "imperfect"),
            **_episode_summary([best]),
            sha256=imperfect_digests,
        ),
        checkpoints=rows,
    )
    if args.n_pairs > 0:
        many = _record_pairs(model, normalizer, env, MANY_SEED, args.n_pairs)
        many_digests = array_digests(_to_demos(many).save(out_dir / "imperfect_many.npz"))
        manifest["imperfect_many"] = dict(
            file="imperfect_many.npz", checkpoint_step=step, **_episode_summary(many), sha256=many_digests
        )
        expert_dir = Path(args.expert_run_dir) if args.expert_run_dir else run_dir
        if (expert_dir / "FINISHED").exists():
            expert_rows = read_checkpoints(expert_dir) if expert_dir != run_dir else rows
            final = int(expert_rows[-1]["step"]) if args.expert_step is None else args.expert_step
            expert, expert_norm = load_policy(
                expert_dir / f"ckpt_{final}.zip", expert_dir / f"ckpt_{final}_vecnormalize.pkl", env_id
            )
            experts = _record_pairs(expert, expert_norm, env, EXPERT_SEED, args.n_pairs)
            expert_digests = array_digests(_to_demos(experts).save(out_dir / "expert.npz"))
            if expert_dir != run_dir:
                manifest["expert_training_commands"] = _training_commands(json.loads((expert_dir / "config.json").read_text()))
                manifest["expert_checkpoints"] = expert_rows
            manifest["expert"] = dict(
                file="expert.npz",
                checkpoint_step=final,
                selection="final checkpoint" if args.expert_step is None else "forced with --expert-step",
                policy=_copy_policy(expert_dir, final, out_dir, "expert"),
                **_episode_summary(experts),
                sha256=expert_digests,
            )
    (out_dir / "manifest.json").write_text(_to_json(manifest) + "\n")
    print(
        f"{out_dir / 'imperfect.npz'}: checkpoint {step}, return {best.episode_return:.2f} (target {target}), "
        f"{len(best)} pairs; expert: {'yes' if 'expert' in manifest else 'no'}",
        flush=True,
    )


def main(argv: Sequence[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="sb3-softcon experts", description=__doc__.split("\n\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    p_train = sub.add_parser("train", help="train a PPO expert on the dense reward")
    p_train.add_argument("--env", required=True, choices=sorted(EXPERT_HYPERPARAMS))
    p_train.add_argument("--seed", type=int, default=0)
    p_train.add_argument("--total-timesteps", type=int, default=None, help="default: the zoo's n_timesteps")
    p_train.add_argument("--run-dir", default=None, help="default: runs/experts/<env>/seed<seed>")
    p_train.add_argument("--early-until", type=int, default=100_000)
    p_train.add_argument("--early-freq", type=int, default=5_000)
    p_train.add_argument("--freq", type=int, default=25_000)
    p_train.add_argument("--n-eval-episodes", type=int, default=5)
    p_train.add_argument("--hyperparams", choices=["tuned", *HYPERPARAM_PRESETS], default="tuned", help="zoo entry to use")
    p_train.add_argument("--resume", action="store_true", help="continue from the last checkpoint of --run-dir")
    p_train.add_argument("--gamma", type=float, default=None, help="discount of a new run instead of the entry's")
    p_train.add_argument(
        "--policy-obs-dims", type=int, default=None, help="the policy reads only the first N observation entries"
    )
    p_train.set_defaults(func=train)
    p_rec = sub.add_parser("record", help="record demonstrations from a trained run")
    p_rec.add_argument("--env", required=True, choices=sorted(EXPERT_HYPERPARAMS))
    p_rec.add_argument("--seed", type=int, default=0, help="training seed of the run")
    p_rec.add_argument("--run-dir", default=None)
    p_rec.add_argument("--out-dir", default=None, help="default: demos/<env>")
    p_rec.add_argument("--target", type=float, default=None, help="default: the paper's Demo return")
    p_rec.add_argument("--min-step", type=int, default=0, help="only consider checkpoints from this step on")
    p_rec.add_argument("--checkpoint-step", type=int, default=None, help="force the imperfect checkpoint")
    p_rec.add_argument("--expert-run-dir", default=None, help="run of the expert (default: --run-dir)")
    p_rec.add_argument("--expert-step", type=int, default=None, help="expert checkpoint (default: the final one)")
    p_rec.add_argument("--n-candidates", type=int, default=10, help="episodes of the chosen checkpoint to pick from")
    p_rec.add_argument("--n-pairs", type=int, default=5_000, help="pairs of imperfect_many/expert (0: skip them)")
    p_rec.set_defaults(func=record)
    p_stamp = sub.add_parser("stamp", help="add array digests and (if it replays bit for bit here) the CPU to a manifest")
    p_stamp.add_argument("--env", required=True, choices=sorted(EXPERT_HYPERPARAMS))
    p_stamp.add_argument("--out-dir", default=None, help="the task folder (default: demos/<env>)")
    p_stamp.set_defaults(func=stamp)
    argv = list(sys.argv[1:] if argv is None else argv)
    args = parser.parse_args(argv)
    args.command_line = " ".join(["sb3-softcon experts", *argv])  # recorded in config / manifest
    args.func(args)


if __name__ == "__main__":
    main()
