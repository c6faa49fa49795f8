"""The expert pipeline end to end at a tiny budget: train, resume, record, replay (experts.py's CLI)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import VecNormalize

from sb3_softconstraint.common.demos import Demonstrations
from sb3_softconstraint.common.policies import ObservationPrefix, load_policy
from sb3_softconstraint.common.rollout import rollout
from sb3_softconstraint.envs import make_sparse_env
from sb3_softconstraint.tools.experts import HYPERPARAM_PRESETS, LinearDecay, _ppo_kwargs, checkpoint_schedule, main

ENV = "InvertedDoublePendulum-v5"


def _train(run_dir: Path, total: int, *extra: str) -> None:
    main(
        [
            "train",
            "--env",
            ENV,
            "--seed",
            "3",
            "--hyperparams",
            "mujoco-defaults",
            "--total-timesteps",
            str(total),
            "--early-until",
            "0",
            "--freq",
            "1024",
            "--n-eval-episodes",
            "2",
            "--run-dir",
            str(run_dir),
            *extra,
        ]
    )


def _record(run_dir: Path, out_dir: Path, *extra: str) -> None:
    main(["record", "--env", ENV, "--run-dir", str(run_dir), "--out-dir", str(out_dir), *extra])


def _steps(run_dir: Path) -> list[int]:
    with open(run_dir / "checkpoints.csv") as file:
        return [int(float(row["step"])) for row in csv.DictReader(file)]


def test_checkpoint_schedule_by_enumeration() -> None:
    assert checkpoint_schedule(100, early_until=20, early_freq=5, freq=30) == [5, 10, 15, 20, 50, 80, 100]
    assert checkpoint_schedule(7, early_until=0, early_freq=5, freq=3) == [3, 6, 7]


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    run_dir = tmp_path_factory.mktemp("expert") / "run"
    _train(run_dir, 2048)
    return run_dir


def test_train_writes_evaluated_checkpoints(trained_run: Path) -> None:
    assert _steps(trained_run) == [1024, 2048]
    for step in (1024, 2048):
        assert (trained_run / f"ckpt_{step}.zip").is_file()
        assert (trained_run / f"ckpt_{step}_vecnormalize.pkl").is_file()
    config = json.loads((trained_run / "config.json").read_text())
    assert config["hyperparams"]["zoo_entry"] == HYPERPARAM_PRESETS["mujoco-defaults"]["zoo_entry"]
    assert (trained_run / "FINISHED").read_text().strip() == "2048"
    # a checkpoint's recorded mean return is what its policy gets again on the same seeds
    with open(trained_run / "checkpoints.csv") as file:
        row = next(csv.DictReader(file))
    model, normalizer = load_policy(trained_run / "ckpt_1024.zip", trained_run / "ckpt_1024_vecnormalize.pkl", ENV)
    env = make_sparse_env(ENV)
    returns = [rollout(model, normalizer, env, seed=10_000 + i).episode_return for i in range(2)]
    assert np.mean(returns) == pytest.approx(float(row["mean_return"]), rel=1e-9)


def test_existing_run_needs_resume_and_resume_keeps_checkpoints(trained_run: Path, tmp_path: Path) -> None:
    import shutil

    run_dir = tmp_path / "copy"
    shutil.copytree(trained_run, run_dir)
    with pytest.raises(FileExistsError, match="--resume"):
        _train(run_dir, 3072)
    _train(run_dir, 3072, "--resume")
    assert _steps(run_dir) == [1024, 2048, 3072]
    assert all((run_dir / f"ckpt_{s}.zip").is_file() for s in (1024, 2048, 3072))
    commands = json.loads((run_dir / "config.json").read_text())["commands"]
    assert len(commands) == 2 and commands[1].endswith("--resume")


def test_record_writes_replayable_demos(trained_run: Path, tmp_path: Path) -> None:
    out = tmp_path / "demos"
    target = 40.0
    _record(trained_run, out, "--target", str(target), "--n-candidates", "3", "--n-pairs", "60")
    manifest = json.loads((out / "manifest.json").read_text())
    imperfect = manifest["imperfect"]
    # the final checkpoint is the expert, so the only intermediate one is chosen
    assert imperfect["checkpoint_step"] == 1024 and manifest["expert"]["checkpoint_step"] == 2048
    # the kept trajectory is the candidate closest to the target (checked against the listed candidates)
    closest = min(imperfect["candidate_returns"], key=lambda r: abs(r - target))
    assert imperfect["returns"][0] == pytest.approx(closest)
    demo = Demonstrations.load(out / "imperfect.npz")
    assert len(demo) == imperfect["lengths"][0]
    assert float(demo.rews.sum()) == pytest.approx(imperfect["returns"][0])
    for name in ("imperfect_many", "expert"):
        assert len(Demonstrations.load(out / f"{name}.npz")) >= 60
    model, normalizer = load_policy(out / imperfect["policy"]["model"], out / imperfect["policy"]["vecnormalize"], ENV)
    episode = rollout(model, normalizer, make_sparse_env(ENV), seed=imperfect["seeds"][0])
    np.testing.assert_allclose(episode.obs, demo.obs, rtol=1e-6, atol=1e-6)


def test_record_unknown_checkpoint_step(trained_run: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="not a checkpoint.*1024, 2048"):
        _record(trained_run, tmp_path, "--checkpoint-step", "999", "--n-pairs", "0")


def test_linear_schedule_preset_decays_the_learning_rate(tmp_path: Path) -> None:
    """tianshou-mujoco: lr 3e-4 decayed linearly to 0 at --total-timesteps (8 envs x 256 steps = 2048 per update)."""
    run_dir = tmp_path / "run"
    main(
        ["train", "--env", ENV, "--hyperparams", "tianshou-mujoco", "--total-timesteps", "4096", "--early-until", "0"]
        + ["--freq", "2048", "--n-eval-episodes", "1", "--run-dir", str(run_dir), "--gamma", "0.995"]
    )
    # checkpoints are taken at the end of a rollout, before its update: the one at 4096 holds the rate of the
    # first update, which ran at progress_remaining = 1 - 2048 / 4096
    model = PPO.load(run_dir / "ckpt_4096.zip", device="cpu")
    assert model.policy.optimizer.param_groups[0]["lr"] == pytest.approx(3e-4 * 0.5)
    assert model.lr_schedule(0.25) == pytest.approx(7.5e-5)
    assert model.n_envs == 8 and not model.normalize_advantage
    hyperparams = json.loads((run_dir / "config.json").read_text())["hyperparams"]
    assert hyperparams["learning_rate"] == "lin_3e-4" and hyperparams["gamma"] == 0.995
    # --gamma replaces the preset's 0.99 in PPO's returns and in VecNormalize's reward scaling
    assert model.gamma == 0.995
    assert VecNormalize.load(str(run_dir / "ckpt_4096_vecnormalize.pkl"), make_vec_env(ENV)).gamma == 0.995
    with pytest.raises(ValueError, match="--gamma only applies to a new run"):
        main(["train", "--env", ENV, "--run-dir", str(run_dir), "--resume", "--gamma", "0.99"])


def test_schedule_strings_other_than_linear_are_refused() -> None:
    assert _ppo_kwargs({"learning_rate": "lin_1e-3"})["learning_rate"] == LinearDecay(1e-3)
    with pytest.raises(ValueError, match="lin_<initial value>"):
        _ppo_kwargs({"learning_rate": "exp_1e-3"})


def test_policy_obs_dims_makes_the_policy_ignore_the_later_entries(tmp_path: Path) -> None:
    """--policy-obs-dims 5 on IDP (9 entries): action and value depend on the first 5 only, and survive a reload."""
    run_dir = tmp_path / "run"
    _train(run_dir, 1024, "--policy-obs-dims", "5")
    model = PPO.load(run_dir / "ckpt_1024.zip", device="cpu")
    assert isinstance(model.policy.features_extractor, ObservationPrefix) and model.policy.features_extractor.features_dim == 5
    obs = np.random.default_rng(0).normal(size=(4, 9)).astype(np.float32)
    changed = obs.copy()
    changed[:, 5:] += 3.0
    changed_head = obs.copy()
    changed_head[:, 4] += 3.0
    with torch.no_grad():
        values = [model.policy.predict_values(torch.as_tensor(o)) for o in (obs, changed, changed_head)]
    actions = [model.predict(o, deterministic=True)[0] for o in (obs, changed, changed_head)]
    np.testing.assert_array_equal(actions[0], actions[1])
    torch.testing.assert_close(values[0], values[1])
    assert not np.allclose(actions[0], actions[2])  # the kept entries still matter
    config = json.loads((run_dir / "config.json").read_text())
    assert config["hyperparams"]["policy_kwargs"]["features_extractor_class"].endswith("policies.ObservationPrefix")
    with pytest.raises(ValueError, match="ObservationPrefix size 12"):
        _train(tmp_path / "too_many", 1024, "--policy-obs-dims", "12")
