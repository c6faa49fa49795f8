"""The Phase 1 options of issue 25: ``bandwidth="demos"``, ``tolerance_scale="demos"`` and ``no_reward_step``;
each against an independent computation, and the defaults Phase 1 chose."""

import inspect
import math

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from helpers import TINY, actor_vector, collect_one_batch
from scipy.spatial.distance import pdist
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_softconstraint import AnnealedMMDPenaltyTRPO, MMDImitation, MMDPenaltyTRPO, SoftConstraintTRPO
from sb3_softconstraint.common.guided import LinearisedProblem, fixed_demo_subset
from sb3_softconstraint.common.mmd import mean_kernel, median_bandwidth


def _demo_features_by_hand(demos) -> np.ndarray:
    """Pendulum's x = [s, clipped a], standardised by the demos' statistics (torch's lower median for the floor)."""
    x = np.concatenate([demos.obs, np.clip(demos.acts.reshape(len(demos.acts), -1), -2.0, 2.0)], axis=1).astype(np.float64)
    std = x.std(axis=0, ddof=1)
    floor = max(np.sort(std)[(len(std) - 1) // 2] * 0.1, 1e-6)
    return (x - x.mean(axis=0)) / np.maximum(std, floor)


def _first_update(model) -> dict[str, float]:
    model.set_logger(configure(None, []))
    collect_one_batch(model)
    model.train()
    return dict(model.logger.name_to_value)


def _rewardless_env():
    return make_vec_env(
        "Pendulum-v1", n_envs=1, seed=0, wrapper_class=gym.wrappers.TransformReward, wrapper_kwargs={"func": lambda r: 0.0}
    )


# ------------------------------------------------------------------------------------------------ validation, defaults
@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("bandwidth", "Demos"),
        ("bandwidth", "pooled"),
        ("tolerance_scale", "demo"),
        ("tolerance_scale", None),
        ("no_reward_step", "skip"),
        ("no_reward_step", None),
    ],
)
def test_bad_values_name_the_parameter(pendulum_demos, name, value):
    with pytest.raises(ValueError, match=name):
        SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, **{name: value}, **TINY)


@pytest.mark.parametrize("cls", [SoftConstraintTRPO, MMDImitation, MMDPenaltyTRPO, AnnealedMMDPenaltyTRPO])
def test_every_mmd_method_accepts_the_demo_bandwidth(pendulum_demos, cls):
    assert cls("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth="demos", **TINY).bandwidth == "demos"


def test_defaults_are_the_phase1_choice(pendulum_demos):
    """The defaults chosen in Phase 1: the kernel and d_0 from the demos alone (d_0 = 0.04 x the demos' reference),
    the recovery step on a reward-free batch; checked against numpy on the demo features built by hand."""
    params = inspect.signature(SoftConstraintTRPO.__init__).parameters
    assert params["tolerance"].default == 0.04
    assert params["tolerance_scale"].default == "demos"
    assert params["no_reward_step"].default == "recovery"
    for cls in (SoftConstraintTRPO, MMDImitation, MMDPenaltyTRPO, AnnealedMMDPenaltyTRPO):
        assert inspect.signature(cls.__init__).parameters["bandwidth"].default == "demos", cls

    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, seed=0, **TINY)
    _first_update(model)
    distances = pdist(_demo_features_by_hand(pendulum_demos))
    sigma = float(np.median(distances))
    assert model.kernel_bandwidth_[0] == pytest.approx(sigma, rel=1e-4)
    reference = 2 * np.exp(-(distances**2) / (2 * sigma**2)).mean()
    assert model.current_tolerance_ == pytest.approx(0.04 * reference * (1 + model.tolerance_growth), rel=1e-4)

    rewardless = SoftConstraintTRPO("MlpPolicy", _rewardless_env(), demos=pendulum_demos, seed=0, **TINY)
    logged = _first_update(rewardless)
    assert logged["train/step_case"] == "no_reward" and logged["train/recovery"] == 1.0
    assert "train/is_line_search_success" in logged


def test_the_earlier_defaults_read_the_first_batch(pendulum_demos):
    """``bandwidth=None, tolerance_scale="initial"`` (the defaults before Phase 1): the pooled median of the first
    batch and the demos, d_0 relative to the first batch's MMD^2."""
    model = SoftConstraintTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=None, tolerance=0.1, tolerance_scale="initial",
        seed=0, **TINY,
    )  # fmt: skip
    model.set_logger(configure(None, []))
    collect_one_batch(model)
    replica = th.Generator(device=model._torch_rng.device)
    replica.set_state(model._torch_rng.get_state())
    agent_x, demo_x = model._standardised_features()
    model.train()
    logged = model.logger.name_to_value
    assert model.kernel_bandwidth_ == [median_bandwidth(agent_x, demo_x, generator=replica)]
    assert model.current_tolerance_ == pytest.approx(0.1 * logged["train/mmd2"] * (1 + model.tolerance_growth), rel=1e-12)


# ------------------------------------------------------------------------------------------------ the MMD helpers
def test_median_bandwidth_of_one_sample_and_mean_kernel_match_numpy():
    x = th.randn(300, 5, generator=th.Generator().manual_seed(0), dtype=th.float64)
    distances = pdist(x.numpy())
    assert median_bandwidth(x) == pytest.approx(float(np.median(distances)), rel=1e-12)
    sigmas = [0.7, 2.0]
    off_diagonal = sum(np.exp(-(distances**2) / (2 * s**2)) for s in sigmas).mean()  # pdist: each distinct pair once
    assert mean_kernel(x, sigmas, chunk_size=64) == pytest.approx(float(off_diagonal), rel=1e-10)
    with pytest.raises(ValueError, match="2"):
        median_bandwidth(x[:1])


def test_fixed_demo_subset_is_the_same_rows_whatever_the_global_seed():
    features = th.arange(5000.0).reshape(2500, 2)
    th.manual_seed(1)
    first = fixed_demo_subset(features, 100)
    th.manual_seed(2)
    assert th.equal(first, fixed_demo_subset(features, 100)) and len(first) == 100
    assert th.equal(fixed_demo_subset(features[:50], 100), features[:50])


# ------------------------------------------------------------------------------------------------ bandwidth="demos"
def test_demo_bandwidth_is_the_median_of_the_demos_alone(pendulum_demos):
    expected = float(np.median(pdist(_demo_features_by_hand(pendulum_demos))))
    sigmas = []
    for seed in (0, 1):
        model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth="demos", seed=seed, **TINY)
        logged = _first_update(model)
        assert model.kernel_bandwidth_[0] == pytest.approx(expected, rel=1e-4)
        assert logged["train/kernel_bandwidth"] == model.kernel_bandwidth_[0]
        sigmas.append(model.kernel_bandwidth_[0])
    assert sigmas[0] == sigmas[1]
    # Not the pooled median of bandwidth=None, which the first batch moves.
    pooled = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=None, seed=0, **TINY)
    _first_update(pooled)
    assert abs(pooled.kernel_bandwidth_[0] - expected) > 1e-2 * expected


# ------------------------------------------------------------------------------------------------ tolerance_scale="demos"
@pytest.mark.parametrize("estimator", ["unbiased", "biased"])
def test_demo_tolerance_scale_is_seed_free_and_matches_numpy(pendulum_demos, estimator):
    """d_0 = tolerance x 2 mean_{i != j} k(y_i, y_j): the same for two seeds whose first batches differ."""
    tolerance = 0.1
    d0, first_mmd2 = [], []
    for seed in (0, 1):
        model = SoftConstraintTRPO(
            "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth="demos", tolerance=tolerance,
            tolerance_scale="demos", tolerance_growth=0.0, mmd_estimator=estimator, seed=seed, **TINY,
        )  # fmt: skip
        logged = _first_update(model)
        d0.append(model.current_tolerance_)
        first_mmd2.append(logged["train/mmd2"])
        assert logged["train/tolerance"] == model.current_tolerance_
    assert abs(first_mmd2[0] - first_mmd2[1]) > 0.01 * abs(first_mmd2[0])
    assert d0[0] == d0[1]

    y = _demo_features_by_hand(pendulum_demos)
    distances = pdist(y)
    sigma = float(np.median(distances))
    kernel_mean = np.exp(-(distances**2) / (2 * sigma**2)).mean()
    m = len(y)
    if estimator == "biased":
        kernel_mean = (1 + (m - 1) * kernel_mean) / m
    assert d0[0] == pytest.approx(tolerance * 2 * kernel_mean, rel=1e-4)


def test_demo_tolerance_scale_with_a_given_bandwidth_ignores_the_first_batch(pendulum_demos):
    d0 = []
    for seed in (0, 1):
        model = SoftConstraintTRPO(
            "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=2.0, tolerance=0.1, tolerance_scale="demos",
            tolerance_growth=0.0, seed=seed, **TINY,
        )  # fmt: skip
        _first_update(model)
        d0.append(model.current_tolerance_)
    distances = pdist(_demo_features_by_hand(pendulum_demos))
    assert d0[0] == d0[1] == pytest.approx(0.1 * 2 * np.exp(-(distances**2) / 8.0).mean(), rel=1e-4)


def test_demo_tolerance_scale_is_floored_at_the_noise_level(pendulum_demos):
    """A sigma far below the demos' spacing makes every kernel value ~0: d_0 is read against the noise level instead."""
    model = SoftConstraintTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=1e-3, tolerance=0.1, tolerance_scale="demos",
        tolerance_growth=0.0, seed=0, **TINY,
    )  # fmt: skip
    with pytest.warns(UserWarning, match="noise level"):
        _first_update(model)
    assert model.current_tolerance_ == pytest.approx(0.1 * (1 / TINY["n_steps"] + 1 / len(pendulum_demos)), rel=1e-12)


# ------------------------------------------------------------------------------------------------ no_reward_step, model level
def test_no_reward_step_none_keeps_the_actor(pendulum_demos):
    model = SoftConstraintTRPO("MlpPolicy", _rewardless_env(), demos=pendulum_demos, no_reward_step="none", seed=0, **TINY)
    model.set_logger(configure(None, []))
    collect_one_batch(model)
    before = actor_vector(model).clone()
    model.train()
    logged = model.logger.name_to_value
    assert th.equal(actor_vector(model), before)
    assert logged["train/step_case"] == "no_reward" and logged["train/batch_has_reward"] == 0.0
    assert logged["train/recovery"] == 0.0 and logged["train/constraint_violation"] > 0
    assert "train/is_line_search_success" not in logged and logged["train/kl_divergence_loss"] == 0.0


def test_no_reward_step_recovery_moves_the_actor_down_the_mmd(pendulum_demos):
    model = SoftConstraintTRPO("MlpPolicy", _rewardless_env(), demos=pendulum_demos, no_reward_step="recovery", seed=0, **TINY)
    model.set_logger(configure(None, []))
    collect_one_batch(model)
    before = actor_vector(model).clone()
    model.train()
    logged = model.logger.name_to_value
    assert not th.equal(actor_vector(model), before)
    assert logged["train/step_case"] == "no_reward" and logged["train/recovery"] == 1.0
    assert logged["train/is_line_search_success"] == 1.0 and logged["train/predicted_mmd2_change"] < 0


class _PinnedViolation(SoftConstraintTRPO):
    """Pins d_k so that the violation is c = kappa sqrt(2 delta s) (kappa < 1: feasible; kappa < 0: satisfied)."""

    kappa = 0.5

    def _choose_step(self, problem, mmd2_now):
        self.violation = self.kappa * math.sqrt(2.0 * self.target_kl * problem.s)
        self.current_tolerance_ = mmd2_now - self.violation
        self.proposal = super()._choose_step(problem, mmd2_now)
        self.b = problem.b
        return self.proposal


def test_no_reward_step_constrained_restores_the_linearised_constraint(pendulum_demos):
    model = _PinnedViolation(
        "MlpPolicy", _rewardless_env(), demos=pendulum_demos, no_reward_step="constrained", seed=0, **TINY
    )
    model.set_logger(configure(None, []))
    collect_one_batch(model)
    before = actor_vector(model).clone()
    model.train()
    logged = model.logger.name_to_value
    c, x = model.violation, model.proposal.direction
    assert c > 0 and float(model.b @ x) == pytest.approx(-c, rel=1e-6)
    assert logged["train/step_case"] == "no_reward" and logged["train/recovery"] == 0.0
    assert logged["train/is_line_search_success"] == 1.0 and logged["train/predicted_mmd2_change"] < 0
    assert not th.equal(actor_vector(model), before)


def test_no_reward_step_constrained_keeps_the_actor_when_the_constraint_holds(pendulum_demos):
    model = _PinnedViolation(
        "MlpPolicy", _rewardless_env(), demos=pendulum_demos, no_reward_step="constrained", seed=0, **TINY
    )
    model.kappa = -0.5
    model.set_logger(configure(None, []))
    collect_one_batch(model)
    before = actor_vector(model).clone()
    model.train()
    assert model.proposal.direction is None and th.equal(actor_vector(model), before)
    assert "train/is_line_search_success" not in model.logger.name_to_value


# ------------------------------------------------------------------------------------------------ "constrained", synthetic
def _rewardless_problem(b: th.Tensor, h_diagonal: th.Tensor) -> LinearisedProblem:
    """g = 0, H = diag(h): exact linear cost surrogate and quadratic KL."""
    theta = th.nn.Parameter(th.zeros_like(b))

    def evaluate() -> tuple[float, float, float]:
        x = theta.detach()
        return 0.0, float(b @ x), 0.5 * float(x @ (h_diagonal * x))

    return LinearisedProblem(
        [theta], th.zeros_like(b), b, lambda vec: vec / h_diagonal, lambda vec: vec * h_diagonal, evaluate, False
    )


@pytest.mark.parametrize("kappa", [0.3, 0.999])
def test_constrained_step_with_g_zero_is_the_smallest_step_onto_the_constraint(pendulum_demos, kappa):
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, no_reward_step="constrained", **TINY)
    model.set_logger(configure(None, []))
    delta = model.target_kl
    h = th.tensor([1.0, 2.0, 4.0], dtype=th.float64)
    b = th.tensor([0.3, -0.5, 0.2], dtype=th.float64)
    problem = _rewardless_problem(b, h)
    s = float(b @ (b / h))
    c = kappa * math.sqrt(2 * delta * s)
    model.current_tolerance_ = 1.0
    proposal = model._choose_step(problem, 1.0 + c)
    x = proposal.direction
    assert proposal.case == "no_reward" and not proposal.recovery
    assert float(b @ x) <= -c * (1 - 1e-12)
    assert 0.5 * float(x @ (h * x)) <= delta
    # The smallest KL on the hyperplane b.x = -c is c^2 / (2 s), at x = -(c / s) H^-1 b.
    assert th.allclose(x, -(c / s) * b / h, rtol=1e-12)
    accepted, shrinks, kl = model._line_search(problem, proposal)
    assert accepted and shrinks == 0 and kl == pytest.approx(c * c / (2 * s), rel=1e-9)


def test_constrained_step_with_g_zero_degenerate_cases(pendulum_demos):
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, no_reward_step="constrained", **TINY)
    model.set_logger(configure(None, []))
    delta = model.target_kl
    h = th.tensor([1.0, 2.0, 4.0], dtype=th.float64)
    b = th.tensor([0.3, -0.5, 0.2], dtype=th.float64)
    s = float(b @ (b / h))
    model.current_tolerance_ = 1.0
    # No feasible point: the recovery step, -sqrt(2 delta / s) H^-1 b.
    infeasible = model._choose_step(_rewardless_problem(b, h), 1.0 + 2 * math.sqrt(2 * delta * s))
    assert infeasible.recovery and th.allclose(infeasible.direction, -math.sqrt(2 * delta / s) * b / h, rtol=1e-12)
    # Satisfied, and b = 0 while violated (no step changes MMD^2): no step, no division by zero.
    assert model._choose_step(_rewardless_problem(b, h), 0.5).direction is None
    assert model._choose_step(_rewardless_problem(th.zeros(3, dtype=th.float64), h), 2.0).direction is None
