"""Behaviour of SoftConstraintTRPO on tiny budgets (Pendulum and CartPole, small networks)."""

import dataclasses
import json
import math
import zipfile
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import (
    GUIDED_CLASSES,
    TINY,
    TRPO_COMPARISON,
    actor_vector,
    assert_same_step,
    collect_one_batch,
    controller_demos,
    csv_logged,
    read_progress,
    steps_on_the_same_batch,
)
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure
from stable_baselines3.common.vec_env import SubprocVecEnv, VecNormalize

from sb3_softconstraint import SoftConstraintTRPO
from sb3_softconstraint.shipped import shipped_demos


def test_huge_tolerance_gives_trpo_step(pendulum_demos):
    """With a tolerance MMD^2 can never reach, the update is sb3-contrib TRPO's, parameter for parameter."""
    ours = SoftConstraintTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, tolerance=1e6, tolerance_scale="absolute", bandwidth=1.0,
        seed=3, **TRPO_COMPARISON,
    )  # fmt: skip
    step_ours, step_theirs = steps_on_the_same_batch(ours)
    assert ours.logger.name_to_value["train/step_case"] == "trpo"
    assert ours.logger.name_to_value["train/is_line_search_success"] == 1.0
    assert_same_step(step_ours, step_theirs)


def test_zero_tolerance_drives_mmd_down(tmp_path):
    """With tolerance ~0 the constraint is always violated: recovery steps pull the batch towards the demos."""
    demos = controller_demos("Pendulum-v1", 1000, lambda obs: np.array([2.0 if obs[2] >= 0 else -2.0], dtype=np.float32))
    model = SoftConstraintTRPO(
        "MlpPolicy",
        make_vec_env("Pendulum-v1", n_envs=4, seed=0),
        demos=demos,
        tolerance=1e-9,
        tolerance_scale="absolute",
        tolerance_growth=0.0,
        seed=0,
        target_kl=0.05,
        **{**TINY, "n_steps": 200, "batch_size": 200, "cg_max_steps": 10},
    )
    csv_logged(model, tmp_path)
    model.learn(800 * 13)
    rows = read_progress(tmp_path)
    mmd = np.array([float(row["train/mmd2"]) for row in rows])
    cases = [row["train/step_case"] for row in rows]
    assert set(cases) <= {"recovery", "constrained"} and cases[0] == "recovery"
    assert all(float(row["train/constraint_violation"]) > 0 for row in rows)
    # Each batch is four whole episodes, so MMD^2 is comparable across updates; it falls several-fold.
    assert mmd[-3:].mean() < 0.3 * mmd[:3].mean(), mmd


@pytest.mark.parametrize("scale", ["absolute", "initial"])
def test_tolerance_anneals_geometrically(pendulum_demos, tmp_path, scale):
    d0, eps, k = 0.5, 0.1, 4
    model = SoftConstraintTRPO(
        "MlpPolicy",
        "Pendulum-v1",
        demos=pendulum_demos,
        tolerance=d0,
        tolerance_growth=eps,
        tolerance_scale=scale,
        seed=0,
        **TINY,
    )
    csv_logged(model, tmp_path)
    model.learn(128 * (k + 1))
    rows = read_progress(tmp_path)
    assert len(rows) == k  # updates 0..k-1 are dumped; the (k+1)-th update is not dumped yet
    first_mmd2 = float(rows[0]["train/mmd2"])
    expected_d0 = d0 if scale == "absolute" else d0 * first_mmd2
    logged = [float(row["train/tolerance"]) for row in rows]
    np.testing.assert_allclose(logged, [expected_d0 * (1 + eps) ** i for i in range(k)], rtol=1e-5)
    assert model.current_tolerance_ == pytest.approx(expected_d0 * (1 + eps) ** (k + 1), rel=1e-12)


def trained_state(model) -> dict:
    return {
        "tolerance": model.current_tolerance_,
        "bandwidth": model.kernel_bandwidth_,
        "num_timesteps": model.num_timesteps,
        "n_updates": model._n_updates,
        "policy": {k: v.clone() for k, v in model.policy.state_dict().items()},
        "cost_critic": {k: v.clone() for k, v in model.cost_critic.state_dict().items()},
        "cost_optim": model.cost_critic_optimizer.state_dict(),
        "policy_optim": model.policy.optimizer.state_dict(),
    }


def assert_same_state(a: dict, b: dict) -> None:
    assert a["tolerance"] == b["tolerance"] and a["bandwidth"] == b["bandwidth"]
    assert a["num_timesteps"] == b["num_timesteps"] and a["n_updates"] == b["n_updates"]
    for key in ("policy", "cost_critic"):
        for name in a[key]:
            assert th.equal(a[key][name], b[key][name]), name
    for key in ("cost_optim", "policy_optim"):
        state_a, state_b = a[key]["state"], b[key]["state"]
        assert state_a.keys() == state_b.keys() and len(state_a) > 0
        for index in state_a:
            for name in ("exp_avg", "exp_avg_sq"):
                assert th.equal(state_a[index][name], state_b[index][name])


def test_save_load_learn_keeps_state(pendulum_demos, tmp_path):
    demo_path = pendulum_demos.save(tmp_path / "demos.npz")
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=0)
    model = SoftConstraintTRPO("MlpPolicy", env, demos=str(demo_path), tolerance=0.3, tolerance_growth=0.05, seed=0, **TINY)
    model.learn(2 * 128 * 3)
    state = trained_state(model)
    model.save(tmp_path / "model")

    # The demo arrays are not pickled into the zip; only a reference to their file.
    with zipfile.ZipFile(tmp_path / "model.zip") as archive:
        data = json.loads(archive.read("data"))
        assert "demos" not in data and "_demo_data" not in data
        assert sum(info.file_size for info in archive.infolist()) < 200_000
    assert "demos.npz" in data["demos_reference"]

    # Load with the constructor's hyperparameters passed again (as rl-zoo3 -i does): learned state survives.
    loaded = SoftConstraintTRPO.load(tmp_path / "model", env=env, tolerance=0.3, tolerance_growth=0.05)
    assert_same_state(state, trained_state(loaded))
    loaded.learn(2 * 128 * 2, reset_num_timesteps=False)
    assert loaded._n_updates == 5 and loaded.num_timesteps == 2 * 128 * 5
    assert loaded.current_tolerance_ == pytest.approx(state["tolerance"] * 1.05**2, rel=1e-12)
    assert loaded.kernel_bandwidth_ == state["bandwidth"]


def test_load_without_env_predicts_and_demos_can_be_reattached(pendulum_demos, tmp_path):
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, seed=0, **TINY)
    model.learn(128)
    model.save(tmp_path / "model")
    obs = np.zeros(3, dtype=np.float32)
    expected, _ = model.predict(obs, deterministic=True)

    predictor = SoftConstraintTRPO.load(tmp_path / "model")
    action, _ = predictor.predict(obs, deterministic=True)
    np.testing.assert_allclose(action, expected)

    # In-memory demos leave no reference: learning again names the fix.
    learner = SoftConstraintTRPO.load(tmp_path / "model", env=make_vec_env("Pendulum-v1"))
    with pytest.raises(ValueError, match="set_demos"):
        learner.learn(128)
    learner.set_demos(pendulum_demos)
    learner.learn(128, reset_num_timesteps=False)
    assert learner._n_updates == 2


@dataclasses.dataclass
class Trajectory:
    """Duck-typed stand-in for imitation's Trajectory: one observation more than actions, and the rewards."""

    obs: np.ndarray
    acts: np.ndarray
    rews: np.ndarray


def episodes_of(demos) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(obs with a final observation appended, acts, rews) of each episode of ``demos``."""
    bounds = [*np.flatnonzero(demos.episode_starts), len(demos)]
    return [
        (np.vstack([demos.obs[a:b], demos.obs[b - 1 : b] + 1.0]), demos.acts[a:b], demos.rews[a:b])
        for a, b in zip(bounds[:-1], bounds[1:], strict=True)
    ]


def demo_source(kind: str, pendulum_demos):
    """(env id, the ``demos=`` source, its raw obs/acts/episode_starts/rews) of each kind of source."""
    if kind == "handle":
        with np.load(shipped_demos("Hopper-v5")) as archive:
            return "Hopper-v5", "Hopper-v5", {key: archive[key] for key in archive.files}
    arrays = {key: np.array(getattr(pendulum_demos, key)) for key in ("obs", "acts", "episode_starts", "rews")}
    if kind == "arrays":
        return "Pendulum-v1", dict(arrays), arrays
    if kind == "trajectories":
        return "Pendulum-v1", [Trajectory(*episode) for episode in episodes_of(pendulum_demos)], arrays
    types = pytest.importorskip("imitation.data.types")
    trajectories = [
        types.TrajectoryWithRew(obs=obs, acts=acts, infos=None, terminal=True, rews=rews)
        for obs, acts, rews in episodes_of(pendulum_demos)
    ]
    return "Pendulum-v1", trajectories, arrays


@pytest.mark.parametrize("kind", ["arrays", "trajectories", "imitation", "handle"])
def test_save_demos_and_load_demos_round_trip(kind, pendulum_demos, tmp_path):
    env_id, source, raw = demo_source(kind, pendulum_demos)
    model = SoftConstraintTRPO("MlpPolicy", env_id, demos=source, seed=0, **TINY)
    model.learn(128)
    model.save(tmp_path / "model")
    assert model.save_demos(tmp_path / "demos") == tmp_path / "demos.npz"

    loaded = SoftConstraintTRPO.load(tmp_path / "model", env=make_vec_env(env_id))
    if kind != "handle":  # in-memory demos leave no reference in the model
        with pytest.raises(ValueError, match="load_demos"):
            loaded.learn(128, reset_num_timesteps=False)
    loaded.load_demos(tmp_path / "demos")
    demos = loaded._resolve_demos()
    assert demos.n_pairs == len(raw["obs"]) > 0
    for key, expected in raw.items():
        np.testing.assert_array_equal(getattr(demos, key), expected, err_msg=key)
    assert loaded.demos_reference == str((tmp_path / "demos.npz").resolve())
    before = actor_vector(loaded).clone()
    loaded.learn(128, reset_num_timesteps=False)
    assert loaded._n_updates == 2 and not th.equal(before, actor_vector(loaded))


def test_save_demos_and_load_demos_errors(pendulum_demos, tmp_path):
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", seed=0, **TINY)
    with pytest.raises(ValueError, match="has no demonstrations"):
        model.save_demos(tmp_path / "demos")
    with pytest.raises(FileNotFoundError, match="save_demos"):
        model.load_demos(tmp_path / "demos")
    # A name that is also a shipped handle reads the file or fails, never the shipped demos.
    hopper = SoftConstraintTRPO("MlpPolicy", "Hopper-v5", seed=0, **TINY)
    with pytest.raises(FileNotFoundError, match="save_demos"):
        hopper.load_demos("Hopper-v5")
    assert hopper.demos is None
    # The demos are checked against the spaces when they are attached.
    model.set_demos(pendulum_demos)
    model.save_demos("pendulum")
    with pytest.raises(ValueError, match="shape"):
        hopper.load_demos("pendulum.npz")


@pytest.mark.parametrize("cls", GUIDED_CLASSES, ids=lambda cls: cls.__name__)
def test_every_guided_class_trains_after_load_and_load_demos(cls, pendulum_demos, tmp_path):
    model = cls("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, seed=0, **TINY)
    model.learn(128)
    model.save(tmp_path / "model")
    model.save_demos(tmp_path / "demos")
    loaded = cls.load(tmp_path / "model", env=make_vec_env("Pendulum-v1"))
    loaded.load_demos(tmp_path / "demos")
    assert loaded._resolve_demos() == pendulum_demos
    loaded.learn(128, reset_num_timesteps=False)
    assert loaded._n_updates == 2


def test_same_seed_same_result(pendulum_demos):
    def run() -> tuple[th.Tensor, float]:
        model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, seed=7, **TINY)
        model.learn(128 * 3)
        return actor_vector(model), model.current_tolerance_

    (params_a, tol_a), (params_b, tol_b) = run(), run()
    assert th.equal(params_a, params_b) and tol_a == tol_b


class _Counter(BaseCallback):
    def __init__(self):
        super().__init__()
        self.steps = 0

    def _on_step(self) -> bool:
        self.steps += 1
        return True


def test_discrete_actions_subproc_vecnormalize_callbacks_tensorboard(cartpole_demos, tmp_path):
    env = VecNormalize(make_vec_env("CartPole-v1", n_envs=2, seed=0, vec_env_cls=SubprocVecEnv))
    counter = _Counter()
    model = SoftConstraintTRPO("MlpPolicy", env, demos=cartpole_demos, seed=0, tensorboard_log=str(tmp_path / "tb"), **TINY)
    model.learn(2 * 128 * 2, callback=counter, progress_bar=True)
    env.close()
    assert counter.steps == 2 * 128 // 1
    assert model._n_updates == 2
    assert any((tmp_path / "tb").rglob("events.out.tfevents*"))


def test_demo_features_use_live_vecnormalize_statistics(pendulum_demos):
    env = VecNormalize(make_vec_env("Pendulum-v1", n_envs=1, seed=0))
    model = SoftConstraintTRPO("MlpPolicy", env, demos=pendulum_demos, seed=0, **TINY)
    model.learn(256)
    features = model._demo_features(pendulum_demos).numpy()
    normalised = np.clip((pendulum_demos.obs - env.obs_rms.mean) / np.sqrt(env.obs_rms.var + env.epsilon), -10, 10)
    np.testing.assert_allclose(features[:, :3], normalised, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(features[:, 3:], np.clip(pendulum_demos.acts, -2, 2))


def _save_npz(path: Path, **arrays) -> str:
    np.savez(path, **arrays)
    return str(path)


def test_bad_demos_raise_clear_errors(pendulum_demos, cartpole_demos, tmp_path):
    ok = dict(obs=pendulum_demos.obs, acts=pendulum_demos.acts, episode_starts=pendulum_demos.episode_starts)
    cases = {
        "does not exist|not found|No such": str(tmp_path / "missing.npz"),
        "episode_starts": _save_npz(tmp_path / "nokey.npz", obs=ok["obs"], acts=ok["acts"]),
        "empty|0 pairs": {"obs": np.zeros((0, 3)), "acts": np.zeros((0, 1)), "episode_starts": np.zeros(0, bool)},
        "rows|length": {**ok, "acts": ok["acts"][:-1]},
        "NaN|nan": {**ok, "obs": np.where(np.arange(400)[:, None] == 5, np.nan, ok["obs"])},
        "shape": {**ok, "obs": np.concatenate([ok["obs"], ok["obs"][:, :1]], axis=1)},
    }
    for message, source in cases.items():
        with pytest.raises((ValueError, FileNotFoundError), match=message):
            SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=source, **TINY)
    # Discrete actions outside the env's action space.
    bad_actions = {"obs": cartpole_demos.obs, "acts": cartpole_demos.acts + 2, "episode_starts": cartpole_demos.episode_starts}
    with pytest.raises(ValueError, match="Discrete|range"):
        SoftConstraintTRPO("MlpPolicy", "CartPole-v1", demos=bad_actions, **TINY)
    # No demos at all: learn() names the fix.
    with pytest.raises(ValueError, match="demos="):
        SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", **TINY).learn(128)


def test_batches_without_reward_take_the_recovery_step(pendulum_demos, tmp_path):
    """Zero reward everywhere, episodes truncated inside the batch (SB3 adds gamma V(s_T) to those rewards):
    every batch counts as rewardless, and its step is the recovery step."""
    env = make_vec_env(
        "Pendulum-v1", n_envs=1, seed=0, wrapper_class=gym.wrappers.TransformReward, wrapper_kwargs={"func": lambda r: 0.0}
    )
    model = SoftConstraintTRPO("MlpPolicy", env, demos=pendulum_demos, tolerance=1e6, tolerance_scale="absolute", **TINY)
    csv_logged(model, tmp_path)
    model.learn(128 * 5)  # 640 steps: three time-limit truncations at 200, 400, 600
    rows = read_progress(tmp_path)
    assert rows and all(row["train/batch_has_reward"] == "0.0" for row in rows)
    assert {row["train/step_case"] for row in rows} == {"no_reward"}
    # Only accepted points log their surrogate changes: check that there are some, then that each decreased MMD^2.
    accepted = [row for row in rows if row["train/is_line_search_success"] == "1.0"]
    assert len(accepted) >= len(rows) - 1, [row["train/is_line_search_success"] for row in rows]
    assert all(float(row["train/predicted_mmd2_change"]) < 0 for row in accepted)
    assert all(float(row["train/line_search_shrinks"]) == model.line_search_max_iter for row in rows if row not in accepted)


# ---------------------------------------------------------------------------------------------------------
# The line search on a synthetic linearised problem: H = I in two dimensions, exact linear surrogates
# ---------------------------------------------------------------------------------------------------------
def _synthetic_problem(q: float, r: float, s: float, reward_sign: float = 1.0):
    """g, b with g.g = q, g.b = r, b.b = s and H = I; the surrogates are exactly linear, the KL exactly quadratic.

    ``reward_sign = -1`` makes the evaluated reward surrogate disagree with g (every point lowers it)."""
    from sb3_softconstraint.common.guided import LinearisedProblem

    g = th.tensor([math.sqrt(q), 0.0], dtype=th.float64)
    b_first = r / math.sqrt(q)
    b = th.tensor([b_first, math.sqrt(s - b_first**2)], dtype=th.float64)
    theta = th.nn.Parameter(th.tensor([0.3, -0.2], dtype=th.float64))
    theta_k = theta.detach().clone()

    def evaluate() -> tuple[float, float, float]:
        x = theta.detach() - theta_k
        return reward_sign * float(g @ x), float(b @ x), 0.5 * float(x @ x)

    problem = LinearisedProblem([theta], g, b, lambda vec: vec.clone(), lambda vec: vec.clone(), evaluate, True)
    return problem, theta, theta_k


def _pinned_violation(model, c: float) -> float:
    """Set d_k so that the violation is c for mmd2_now = 1; returns mmd2_now."""
    model.current_tolerance_ = 1.0
    return 1.0 + c


def test_line_search_violated_constraint_accepts_lower_reward(pendulum_demos):
    """c > 0, feasible: the linearised optimum lowers the reward surrogate (q = 1, r = 0.9, s = 1,
    c = 0.9 sqrt(2 delta s): g.x = -0.088) and CPO accepts it, since it only asks b.x <= max(-c, 0) = 0."""
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, target_kl=0.01, **TINY)
    model.set_logger(configure(None, []))
    delta = model.target_kl
    q, r, s = 1.0, 0.9, 1.0
    c = 0.9 * math.sqrt(2 * delta * s)
    problem, theta, theta_k = _synthetic_problem(q, r, s)
    proposal = model._choose_step(problem, _pinned_violation(model, c))
    assert proposal.case == "constrained"
    x = proposal.direction
    assert float(problem.g @ x) == pytest.approx(-0.088, abs=5e-4)  # the number
    assert float(problem.b @ x) == pytest.approx(-c, rel=1e-9)
    accepted, shrinks, kl = model._line_search(problem, proposal)
    assert accepted and shrinks <= 1 and kl <= delta
    assert not th.equal(theta.detach(), theta_k)
    assert model.logger.name_to_value["train/reward_surrogate_gain"] < 0
    assert model.logger.name_to_value["train/predicted_mmd2_change"] < 0


def test_line_search_violated_constraint_rejects_mmd_increase(pendulum_demos):
    """c > 0: a point whose evaluated MMD^2 change is positive is rejected whatever the reward gain."""
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, target_kl=0.01, **TINY)
    model.set_logger(configure(None, []))
    delta = model.target_kl
    problem, theta, theta_k = _synthetic_problem(1.0, 0.9, 1.0)
    proposal = model._choose_step(problem, _pinned_violation(model, 0.5 * math.sqrt(2 * delta)))
    flipped = type(proposal)(-proposal.direction, proposal.accept, proposal.case, proposal.info)  # b.x > 0
    accepted, shrinks, _ = model._line_search(problem, flipped)
    assert not accepted and shrinks == model.line_search_max_iter
    assert th.equal(theta.detach(), theta_k)


@pytest.mark.parametrize("reward_sign, expect_accepted", [(1.0, True), (-1.0, False)])
def test_line_search_satisfied_constraint_needs_reward_gain(pendulum_demos, reward_sign, expect_accepted):
    """c <= 0 (constraint satisfied now): a constrained point must also raise the reward surrogate."""
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, target_kl=0.01, **TINY)
    model.set_logger(configure(None, []))
    delta = model.target_kl
    q, r, s = 1.0, 0.9, 1.0
    c = -0.5 * math.sqrt(2 * delta * s)  # the constraint cuts the trust region
    problem, theta, theta_k = _synthetic_problem(q, r, s, reward_sign)
    proposal = model._choose_step(problem, _pinned_violation(model, c))
    assert proposal.case == "constrained" and proposal.info["lagrange_nu"] > 0
    accepted, _, _ = model._line_search(problem, proposal)
    assert accepted == expect_accepted
    assert th.equal(theta.detach(), theta_k) != expect_accepted


class _ViolatedTRPO(SoftConstraintTRPO):
    """Pins d_k each update so that the constraint is violated but feasible, c = kappa sqrt(2 delta s), with
    kappa^2 = 1 - r_hat^2 / 2 (r_hat the H^-1-cosine of g and b): for r_hat > 0 the linearised optimum then
    lowers the reward surrogate, g.x = sqrt(2 delta q) r_hat (sqrt((1 - r_hat^2) / 2) - kappa) < 0."""

    r_hat = math.nan

    def _choose_step(self, problem, mmd2_now):
        self.r_hat = problem.r / math.sqrt(problem.q * problem.s)
        kappa = math.sqrt(1.0 - self.r_hat**2 / 2.0)
        self.current_tolerance_ = mmd2_now - kappa * math.sqrt(2.0 * self.target_kl * problem.s)
        return super()._choose_step(problem, mmd2_now)


def test_model_constrained_step_with_violation_is_accepted(pendulum_demos):
    """Model level: a constrained step with c > 0 whose linearised optimum lowers the reward surrogate goes
    through the line search and is taken (the old rule, a reward gain on every constrained step, kept theta_k)."""
    for seed in range(10):
        model = _ViolatedTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, seed=seed, **TRPO_COMPARISON)
        collect_one_batch(model)
        before = actor_vector(model).clone()
        model.train()
        if model.r_hat > 0.1:
            break
    else:
        pytest.fail("no seed gave a reward gradient aligned with the MMD^2 gradient")
    logged = model.logger.name_to_value
    assert logged["train/step_case"] == "constrained" and logged["train/constraint_violation"] > 0
    assert logged["train/is_line_search_success"] == 1.0
    assert logged["train/predicted_mmd2_change"] <= 0
    assert logged["train/reward_surrogate_gain"] < 0
    assert not th.equal(actor_vector(model), before)


def test_rollout_ending_on_a_truncation_without_reward_is_rewardless(pendulum_demos, tmp_path):
    """Zero reward, episodes truncated exactly at each rollout's last step: SB3 hands the callback its locals once
    more after the loop, with that step's reward holding gamma V(s_T); only the env's rewards may count."""
    env = make_vec_env(
        "Pendulum-v1",
        n_envs=1,
        seed=0,
        env_kwargs={"max_episode_steps": TINY["n_steps"]},
        wrapper_class=gym.wrappers.TransformReward,
        wrapper_kwargs={"func": lambda r: 0.0},
    )
    model = SoftConstraintTRPO("MlpPolicy", env, demos=pendulum_demos, tolerance=1e6, tolerance_scale="absolute", **TINY)
    csv_logged(model, tmp_path)
    model.learn(TINY["n_steps"] * 3)
    rows = read_progress(tmp_path)
    assert len(rows) == 2  # the third update is not dumped yet
    # the bootstrap really is in the buffer's last reward, so the test exercises the case
    assert model.rollout_buffer.rewards[-1, 0] != 0 and np.all(model.rollout_buffer.rewards[:-1] == 0)
    assert all(row["train/batch_has_reward"] == "0.0" for row in rows)
    assert {row["train/step_case"] for row in rows} == {"no_reward"}
    assert model._rollout_has_reward is False


class _RejectingTRPO(SoftConstraintTRPO):
    """Every point of the line search is rejected (the step itself is the usual one)."""

    def _choose_step(self, problem, mmd2_now):
        proposal = super()._choose_step(problem, mmd2_now)
        self.tried = []

        def reject(reward_gain, cost_change, kl):
            self.tried.append(kl)
            return False

        proposal.accept = reject
        return proposal


def test_failed_line_search_restores_theta_k(pendulum_demos):
    model = _RejectingTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, seed=0, **TRPO_COMPARISON)
    collect_one_batch(model)
    before = {name: p.detach().clone() for name, p in model.policy.named_parameters() if "value" not in name}
    model.train()
    # every point was tried, at shrinking KL, and theta_k is back bit for bit
    assert len(model.tried) == model.line_search_max_iter and model.tried[0] > model.tried[-1] > 0
    for name, param in model.policy.named_parameters():
        if name in before:
            assert th.equal(param.detach(), before[name]), name
    logged = model.logger.name_to_value
    assert logged["train/is_line_search_success"] == 0.0
    assert logged["train/line_search_shrinks"] == model.line_search_max_iter
    assert logged["train/kl_divergence_loss"] == 0.0
    assert "train/predicted_mmd2_change" not in logged  # only an accepted point logs its surrogate changes


class _WarmStartedTRPO(SoftConstraintTRPO):
    """The first update sees an unbiased MMD^2 <= 0, as a behaviour-cloned or warm-started policy can."""

    first_mmd2 = -2e-4

    def _compute_guidance(self):
        value = super()._compute_guidance()
        return self.first_mmd2 if self._n_updates == 0 else value


@pytest.mark.parametrize("first_mmd2", [-2e-4, 0.0])
def test_initial_tolerance_is_floored_at_the_noise_level(pendulum_demos, tmp_path, first_mmd2):
    """tolerance_scale="initial" with a first MMD^2 <= 0 would give d_0 <= 0 for ever (d_k = d_0 (1 + eps)^k);
    d_0 is read against the unbiased estimator's noise level K (1/n + 1/m) instead, with a warning."""
    model = _WarmStartedTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, tolerance=0.1, tolerance_scale="initial", seed=0, **TINY
    )
    model.first_mmd2 = first_mmd2
    csv_logged(model, tmp_path)
    with pytest.warns(UserWarning, match="noise level"):
        model.learn(TINY["n_steps"] * 3)
    floor = 1.0 / TINY["n_steps"] + 1.0 / len(pendulum_demos)  # one kernel, n = 128 batch pairs, m = 400 demo pairs
    rows = read_progress(tmp_path)
    tolerances = [float(row["train/tolerance"]) for row in rows]
    assert tolerances[0] == pytest.approx(0.1 * floor, rel=1e-12)
    assert all(tolerance > 0 for tolerance in tolerances) and model.current_tolerance_ > 0
