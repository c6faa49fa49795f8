"""Shared pieces of the algorithm tests: tiny settings, scripted demonstrators, log readers."""

import csv
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from sb3_contrib import TRPO
from stable_baselines3.common.logger import configure

from sb3_softconstraint import (
    AnnealedMMDPenaltyTRPO,
    Demonstrations,
    MMDImitation,
    MMDPenaltyTRPO,
    POfD,
    PretrainedTRPO,
    SoftConstraintTRPO,
)

#: every demo-guided class of the package
GUIDED_CLASSES = [SoftConstraintTRPO, MMDImitation, PretrainedTRPO, POfD, MMDPenaltyTRPO, AnnealedMMDPenaltyTRPO]
#: the devices of the model-level device tests: the CPU always, CUDA where present
DEVICES = [
    "cpu",
    pytest.param("cuda", marks=pytest.mark.skipif(not th.cuda.is_available(), reason="no CUDA device")),
]

TINY = dict(n_steps=128, batch_size=64, n_critic_updates=2, cg_max_steps=5, policy_kwargs=dict(net_arch=[16, 16]))


def controller_demos(env_id: str, n_steps: int, controller, seed: int = 0) -> Demonstrations:
    """Demos of a fixed controller (not random: the agent's initial policy must be clearly different)."""
    env = gym.make(env_id)
    obs, _ = env.reset(seed=seed)
    records: dict[str, list] = {"obs": [], "acts": [], "episode_starts": [], "rews": []}
    start = True
    for _ in range(n_steps):
        action = controller(obs)
        records["obs"].append(obs)
        records["acts"].append(action)
        records["episode_starts"].append(start)
        obs, reward, terminated, truncated, _ = env.step(action)
        records["rews"].append(reward)
        start = terminated or truncated
        if start:
            obs, _ = env.reset()
    return Demonstrations(**{key: np.array(value) for key, value in records.items()})


def read_progress(folder: Path) -> list[dict[str, str]]:
    """Rows of progress.csv that carry an update (SB3 dumps the logs before train(), so the first has none)."""
    with open(folder / "progress.csv") as file:
        return [row for row in csv.DictReader(file) if row.get("train/mmd2")]


def csv_logged(model, folder: Path) -> None:
    model.set_logger(configure(str(folder), ["csv"]))


def actor_vector(model) -> th.Tensor:
    return th.cat([p.detach().flatten() for name, p in model.policy.named_parameters() if "value" not in name])


def collect_one_batch(model) -> None:
    """Fill the model's rollout buffer once, as learn() does before train()."""
    _, callback = model._setup_learn(model.n_steps * model.n_envs)
    callback.on_training_start(locals(), globals())
    assert model.collect_rollouts(model.env, callback, model.rollout_buffer, model.n_steps)


#: small settings for comparing one update with sb3-contrib TRPO's
TRPO_COMPARISON = dict(n_steps=256, batch_size=64, n_critic_updates=2, cg_max_steps=10, policy_kwargs=dict(net_arch=[16, 16]))


def steps_on_the_same_batch(ours, seed: int = 123) -> tuple[th.Tensor, th.Tensor]:
    """The actor step of ``ours`` and of sb3-contrib TRPO from the same parameters on the very same batch.

    ``ours`` must be built on Pendulum-v1 with :data:`TRPO_COMPARISON`; both CG solvers start from the same
    random vector.
    """
    theirs = TRPO("MlpPolicy", "Pendulum-v1", seed=0, **TRPO_COMPARISON)
    theirs.policy.load_state_dict(ours.policy.state_dict())
    collect_one_batch(ours)
    theirs._setup_learn(ours.n_steps)
    for name in ("observations", "actions", "rewards", "episode_starts", "values", "log_probs", "advantages", "returns"):
        setattr(theirs.rollout_buffer, name, getattr(ours.rollout_buffer, name).copy())
    theirs.rollout_buffer.full = True
    before = actor_vector(ours).clone()
    th.manual_seed(seed)
    theirs.train()
    th.manual_seed(seed)
    ours.train()
    return actor_vector(ours) - before, actor_vector(theirs) - before


def assert_same_step(step_ours: th.Tensor, step_theirs: th.Tensor) -> None:
    assert step_theirs.norm() > 1e-3
    # Equal up to float rounding: the batch is summed in another order, which CG amplifies to ~1e-5.
    assert (step_ours - step_theirs).norm() < 1e-4 * step_theirs.norm()


def pair_count(xs, ys) -> float:
    """P(X > Y) by brute force over all pairs of runs, ties counting half."""
    return sum((x > y) + 0.5 * (x == y) for x in xs for y in ys) / (len(xs) * len(ys))


def wait_for(condition, timeout: float, what: str, poll: float = 0.1):
    """``condition()``'s first truthy result, polled every ``poll`` seconds; the test fails after ``timeout``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        result = condition()
        if result:
            return result
        time.sleep(poll)
    pytest.fail(f"timed out waiting for {what}")
