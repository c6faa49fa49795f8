"""The shipped demonstrations under demos/<task>/: they load, match their manifest, and replay exactly."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest

from sb3_softconstraint.common.demos import Demonstrations
from sb3_softconstraint.common.policies import load_policy
from sb3_softconstraint.common.rollout import rollout
from sb3_softconstraint.envs import make_sparse_env
from sb3_softconstraint.paper import DEMO_RETURNS

DEMOS = Path(__file__).resolve().parents[1] / "demos"
DEMO_FILES = {"imperfect": 1, "imperfect_many": 5_000, "expert": 5_000}  # minimum pairs of each file
#: (task, file) not shipped yet, with the reason; every other (task, file) must be there
PENDING: dict[tuple[str, str], str] = {}


def _cases(names: list[str]) -> list[Any]:
    cases = []
    for env_id in DEMO_RETURNS:
        for name in names:
            reason = PENDING.get((env_id, name))
            cases.append(pytest.param(env_id, name, marks=pytest.mark.skip(reason=reason)) if reason else (env_id, name))
    return cases


def test_every_task_is_listed() -> None:
    for env_id in DEMO_RETURNS:
        manifest = _manifest(env_id)
        for name in DEMO_FILES:
            pending = (env_id, name) in PENDING
            # a pending file is absent from the folder and the manifest; a shipped one is in both
            assert (name in manifest) == (DEMOS / env_id / f"{name}.npz").is_file() == (not pending), (env_id, name)


def _manifest(env_id: str) -> dict[str, Any]:
    return json.loads((DEMOS / env_id / "manifest.json").read_text())


@pytest.mark.parametrize(("env_id", "name"), _cases(sorted(DEMO_FILES)))
def test_demo_loads_and_matches_manifest(env_id: str, name: str) -> None:
    env = gym.make(env_id)
    entry = _manifest(env_id)[name]
    demos = Demonstrations.load(DEMOS / env_id / entry["file"], env.observation_space, env.action_space)
    assert demos.n_pairs == entry["n_pairs"] >= DEMO_FILES[name]
    assert demos.n_episodes == entry["n_episodes"]
    np.testing.assert_array_equal(demos.episode_lengths(), entry["lengths"])
    np.testing.assert_allclose(demos.episode_returns(), entry["returns"], rtol=1e-5, atol=1e-3)
    assert np.all(env.action_space.low <= demos.acts) and np.all(demos.acts <= env.action_space.high)


@pytest.mark.parametrize("env_id", DEMO_RETURNS)
def test_imperfect_demo_is_close_to_paper(env_id: str) -> None:
    manifest = _manifest(env_id)
    (imperfect_return,) = manifest["imperfect"]["returns"]
    assert manifest["paper_demo_return"] == DEMO_RETURNS[env_id]
    assert abs(imperfect_return - DEMO_RETURNS[env_id]) <= 0.15 * abs(DEMO_RETURNS[env_id])


@pytest.mark.parametrize(("env_id", "name"), _cases(["expert"]))
def test_expert_is_better_than_imperfect(env_id: str, name: str) -> None:
    manifest = _manifest(env_id)
    (imperfect_return,) = manifest["imperfect"]["returns"]
    assert manifest[name]["mean_return"] > imperfect_return
    assert manifest[name]["checkpoint_step"] > manifest["imperfect"]["checkpoint_step"]


@pytest.mark.parametrize(("env_id", "name"), _cases(["imperfect", "expert"]))
def test_replaying_shipped_policy_reproduces_demo(env_id: str, name: str) -> None:
    manifest = _manifest(env_id)
    entry = manifest[name]
    stats = entry["policy"]["vecnormalize"]
    model, normalizer = load_policy(
        DEMOS / env_id / entry["policy"]["model"], DEMOS / env_id / stats if stats else None, env_id
    )
    episode = rollout(model, normalizer, make_sparse_env(env_id), seed=entry["seeds"][0])
    assert len(episode) == entry["lengths"][0]
    assert episode.episode_return == pytest.approx(entry["returns"][0], rel=1e-6, abs=1e-6)
    assert episode.sparse_return == entry["sparse_returns"][0]
    demos = Demonstrations.load(DEMOS / env_id / entry["file"])
    np.testing.assert_allclose(episode.obs, demos.obs[: len(episode)], rtol=1e-5, atol=1e-5)
