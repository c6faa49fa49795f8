"""The soft constraint's departures from the paper: how the tolerance lets go, the checked line search, mean-action
features; and the release of Penalty + Ann. Each is off by default (tests/test_seeding.py pins the default)."""

import json
import math
from collections import deque

import numpy as np
import pytest
import torch as th
from helpers import TINY, TRPO_COMPARISON, collect_one_batch, csv_logged, read_progress
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.logger import configure

from sb3_softconstraint import AnnealedMMDPenaltyTRPO, Demonstrations, SoftConstraintTRPO
from sb3_softconstraint.common.guided import release_threshold
from sb3_softconstraint.common.mmd import ReweightedMMD2
from sb3_softconstraint.shipped import shipped_demos
from sb3_softconstraint.zoo.callbacks import ProgressCSV


def _gaussian(x: np.ndarray, y: np.ndarray, sigmas: list[float]) -> np.ndarray:
    squared = ((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)
    return sum(np.exp(-squared / (2 * sigma**2)) for sigma in sigmas)


def _weighted_mmd2(x: np.ndarray, y: np.ndarray, w: np.ndarray, sigmas: list[float], unbiased: bool) -> float:
    """MMD^2 of the w-weighted x against y, by explicit sums over the kernel matrices."""
    kxx, kyy, kxy = _gaussian(x, x, sigmas), _gaussian(y, y, sigmas), _gaussian(x, y, sigmas)
    m = len(y)
    if unbiased:
        off = ~np.eye(len(x), dtype=bool)
        pair_w = np.outer(w, w)
        term_xx = (pair_w * kxx)[off].sum() / pair_w[off].sum()
        term_yy = kyy[~np.eye(m, dtype=bool)].sum() / (m * (m - 1))
    else:
        term_xx = w @ kxx @ w / w.sum() ** 2
        term_yy = kyy.sum() / m**2
    return float(term_xx + term_yy - 2 * (w @ kxy).sum() / (w.sum() * m))


@pytest.mark.parametrize("unbiased", [True, False])
@pytest.mark.parametrize("sigmas", [[1.3], [0.7, 2.0]])
def test_reweighted_mmd2_matches_explicit_sums_and_is_mmd2_at_uniform_weights(unbiased, sigmas):
    from sb3_softconstraint.common.mmd import mmd2

    rng = np.random.default_rng(0)
    x, y, w = rng.normal(size=(30, 3)), rng.normal(0.5, 1.0, size=(20, 3)), rng.uniform(0.1, 3.0, size=30)
    reweighted = ReweightedMMD2(th.tensor(x), th.tensor(y), sigmas, unbiased=unbiased, chunk_size=7)
    assert reweighted(th.tensor(w)) == pytest.approx(_weighted_mmd2(x, y, w, sigmas, unbiased), rel=1e-9)
    assert reweighted(th.ones(30)) == pytest.approx(float(mmd2(th.tensor(x), th.tensor(y), sigmas, unbiased)), rel=1e-9)
    # self-normalised: a common factor of the weights changes nothing
    assert reweighted(th.tensor(5 * w)) == pytest.approx(reweighted(th.tensor(w)), rel=1e-12)
    with pytest.raises(ValueError, match="non-negative"):
        reweighted(th.tensor(-w))
    if unbiased:  # every weight on one pair: no two pairs to compare
        assert reweighted(th.eye(30)[0].double()) == float("inf")


def test_growth_per_step_compounds_over_the_steps_of_each_update(pendulum_demos, tmp_path):
    d0, eps, k = 0.5, 1e-3, 3
    model = SoftConstraintTRPO("MlpPolicy", make_vec_env("Pendulum-v1", n_envs=2, seed=0), demos=pendulum_demos,
                               tolerance=d0, tolerance_growth=eps, tolerance_scale="absolute",
                               tolerance_growth_unit="step", seed=0, **TINY)  # fmt: skip
    csv_logged(model, tmp_path)
    model.learn(2 * 128 * (k + 1))
    logged = [float(row["train/tolerance"]) for row in read_progress(tmp_path)]
    # 2 envs x 128 steps per update
    np.testing.assert_allclose(logged, [d0 * (1 + eps) ** (256 * i) for i in range(k)], rtol=1e-9)


def _episodes(*sparse_returns: float, window: int = 4) -> deque:
    """A full ``ep_info_buffer`` of ``window`` episodes, the last ones with these sparse returns."""
    values = [*[0.0] * (window - len(sparse_returns)), *sparse_returns]
    return deque(({"r": 0.0, "l": 10, "t": 0.0, "sparse_r": value} for value in values), maxlen=window)


def test_the_tolerance_doubles_each_update_once_a_full_window_passes_release_return(pendulum_demos, tmp_path):
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, tolerance=0.1, tolerance_scale="absolute",
                               tolerance_growth=0.01, release_return=5.0, stats_window_size=4, **TINY)  # fmt: skip
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.kernel_bandwidth_ = [1.0]
    model.current_tolerance_ = 0.1
    model._after_update()  # no episode yet
    assert model.current_tolerance_ == pytest.approx(0.1 * 1.01, rel=1e-12)
    model.ep_info_buffer = deque(list(_episodes(10.0, 10.0, 10.0, window=4))[1:], maxlen=4)  # 3 of 4: not yet
    model._after_update()
    model.ep_info_buffer = _episodes(4.0, 5.5, 5.0, 5.0)  # mean 4.875 < 5
    model._after_update()
    assert model.current_tolerance_ == pytest.approx(0.1 * 1.01**3, rel=1e-12)
    assert model.logger.name_to_value["train/released"] == 0.0
    model.ep_info_buffer = _episodes(4.0, 6.0, 5.0, 5.0)  # mean 5 reaches it
    model._after_update()
    model._after_update()
    assert model.current_tolerance_ == pytest.approx(0.1 * 1.01**5 * 4, rel=1e-12)
    assert model.logger.name_to_value["train/released"] == 1.0
    for _ in range(40):  # MMD^2 <= 2 per kernel: d_k stops at 4 per kernel, finite
        model._after_update()
    assert model.current_tolerance_ == 4.0
    model.ep_info_buffer = deque([{"r": 0.0, "l": 10, "t": 0.0}] * 4, maxlen=4)  # an env without SparseReward
    with pytest.warns(UserWarning, match="no training episode has a sparse return"):
        model._after_update()


def test_a_growth_that_overflows_leaves_a_finite_tolerance(pendulum_demos, tmp_path):
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, tolerance_growth=1.0,
                               tolerance_growth_unit="step", **TINY)  # fmt: skip
    csv_logged(model, tmp_path)
    model.learn(128 * 3)  # 2^128 per update overflows a float at once
    assert model.current_tolerance_ == 4.0 * len(model.kernel_bandwidth_)
    assert [float(row["train/tolerance"]) for row in read_progress(tmp_path)][1:] == [4.0]


def test_release_return_demos_reads_the_shipped_manifest_and_refuses_other_demos(pendulum_demos):
    manifest = json.loads((shipped_demos("Hopper-v5").parent / "manifest.json").read_text())
    hopper = Demonstrations.load("Hopper-v5")
    assert release_threshold("demos", hopper) == np.mean(manifest["imperfect"]["sparse_returns"])
    assert release_threshold(3, hopper) == 3.0 and release_threshold(None, hopper) is None
    with pytest.raises(ValueError, match="not shipped ones: give their sparse episode return as a number"):
        release_threshold("demos", pendulum_demos)
    for bad in ("expert", True, float("nan"), [1.0]):
        with pytest.raises(ValueError, match="release_return must be"):
            SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, release_return=bad, **TINY)
    with pytest.raises(ValueError, match="tolerance_growth_unit must be one of"):
        SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, tolerance_growth_unit="episode", **TINY)
    with pytest.raises(ValueError, match="agent_actions must be one of"):
        SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, agent_actions="noisy", **TINY)


def test_penalty_release_halves_lambda_each_update_once_passed(pendulum_demos, tmp_path):
    model = AnnealedMMDPenaltyTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, penalty_decay=0.9, release_return=2.0,
                                   **TINY)  # fmt: skip
    model.set_logger(configure(str(tmp_path), ["csv"]))
    model.ep_info_buffer = _episodes(1.0, window=100)
    model._after_update()
    assert model.penalty_at(3) == pytest.approx(0.9**3, rel=1e-12)
    model.ep_info_buffer = _episodes(*[2.0] * 100, window=100)
    model._after_update()
    model._after_update()
    assert model.penalty_at(3) == pytest.approx(0.9**3 / 4, rel=1e-12)


def _checked_model(pendulum_demos, **kwargs) -> SoftConstraintTRPO:
    env = make_vec_env("Pendulum-v1", n_envs=2, seed=3)
    settings = {**TRPO_COMPARISON, "n_steps": 64}
    model = SoftConstraintTRPO("MlpPolicy", env, demos=pendulum_demos, cost_gamma=0.9, seed=3, **settings, **kwargs)
    collect_one_batch(model)
    model._compute_guidance()
    return model


def _perturb_actor(model, scale: float = 0.05) -> None:
    generator = th.Generator().manual_seed(1)
    with th.no_grad():
        for name, param in model.policy.named_parameters():
            if "value" not in name:
                param.add_(scale * th.randn(param.shape, generator=generator))


@pytest.mark.parametrize("cap", [None, 50])
def test_reweighted_change_is_the_windowed_ratio_weighted_mmd2_by_explicit_loops(pendulum_demos, cap):
    """Each pair weighted by the product of its episode's ratios over its last 1 / (1 - cost_gamma) = 10 steps;
    with ``mmd_max_batch_samples`` only the subsample's pairs."""
    model = _checked_model(pendulum_demos, mmd_max_batch_samples=cap)
    index = model._guidance_sample[2]
    buffer = model.rollout_buffer
    obs, actions, starts = buffer.observations.copy(), buffer.actions.copy(), buffer.episode_starts.copy()
    agent_x, demo_x = (sample.double().numpy() for sample in model._guidance_sample[:2])
    change = model._reweighted_mmd2_change()
    assert change() == pytest.approx(0.0, abs=1e-12)

    def log_prob() -> np.ndarray:
        with th.no_grad():
            flat = th.as_tensor(obs.reshape(-1, obs.shape[-1]))
            return model.policy.get_distribution(flat).log_prob(th.as_tensor(actions.reshape(-1, 1))).double().numpy()

    before = log_prob().reshape(64, 2)
    _perturb_actor(model)
    log_ratio = log_prob().reshape(64, 2) - before
    weights = np.zeros((64, 2))
    for env in range(2):
        for t in range(64):
            total, step = 0.0, t
            while step >= 0 and step > t - 10:
                total += log_ratio[step, env]
                if starts[step, env]:
                    break
                step -= 1
            weights[t, env] = math.exp(total)
    sigmas = list(model.kernel_bandwidth_)
    weights = weights.reshape(-1) if index is None else weights.reshape(-1)[index.cpu().numpy()]
    assert len(weights) == len(agent_x) == (cap or 128)
    expected = _weighted_mmd2(agent_x, demo_x, weights, sigmas, True) - _weighted_mmd2(
        agent_x, demo_x, np.ones(len(weights)), sigmas, True
    )
    assert abs(expected) > 1e-6
    assert change() == pytest.approx(expected, rel=1e-6)


def test_checked_line_search_reads_the_check_and_logs_both_predictions(pendulum_demos):
    from test_softcon import _pinned_violation, _synthetic_problem

    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, target_kl=0.01, **TINY)
    model.set_logger(configure(None, []))
    problem, theta, theta_k = _synthetic_problem(1.0, 0.9, 1.0)
    c = 0.5 * math.sqrt(2 * model.target_kl)
    proposal = model._choose_step(problem, _pinned_violation(model, c))
    proposal.check = lambda: 0.5  # the reweighted batch says MMD^2 rises at every point: rejected
    accepted, shrinks, _ = model._line_search(problem, proposal)
    assert not accepted and shrinks == model.line_search_max_iter and th.equal(theta.detach(), theta_k)
    proposal.check = lambda: -c  # says it falls enough: accepted, both predictions logged
    accepted, _, _ = model._line_search(problem, proposal)
    assert accepted
    assert model.logger.name_to_value["train/reweighted_mmd2_change"] == -c
    assert model.logger.name_to_value["train/predicted_mmd2_change"] == pytest.approx(-c, rel=1e-9)


def test_mean_action_features_measure_the_policy_mean_and_a_checked_run_trains(pendulum_demos, tmp_path):
    model = _checked_model(pendulum_demos, agent_actions="mean")
    obs = model.rollout_buffer.observations.reshape(-1, 3)
    with th.no_grad():
        mean_actions = model.policy.get_distribution(th.as_tensor(obs)).mode().numpy()
    demo_x = np.concatenate([pendulum_demos.obs, pendulum_demos.acts], axis=1).astype(np.float64)
    agent_x = np.concatenate([obs, np.clip(mean_actions, -2.0, 2.0)], axis=1).astype(np.float64)
    center, scale = demo_x.mean(0), demo_x.std(0, ddof=1)
    scale = np.maximum(scale, max(np.median(scale) * 0.1, 1e-6))
    expected = _weighted_mmd2((agent_x - center) / scale, (demo_x - center) / scale, np.ones(128),
                              list(model.kernel_bandwidth_), True)  # fmt: skip
    assert model.logger.name_to_value["train/mmd2"] == pytest.approx(expected, rel=1e-5)

    trained = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, agent_actions="mean",
                                 checked_constraint=True, seed=0, **TINY)  # fmt: skip
    csv_logged(trained, tmp_path)
    trained.learn(128 * 4)
    rows = read_progress(tmp_path)
    assert len(rows) == 3 and all(math.isfinite(float(row["train/mmd2"])) for row in rows)
    searched = [row for row in rows if row.get("train/is_line_search_success") == "1.0"]
    assert searched and all(row["train/reweighted_mmd2_change"] for row in searched)


def test_progress_csv_goes_into_sb3_logdir(pendulum_demos, tmp_path, monkeypatch):
    monkeypatch.setenv("SB3_LOGDIR", str(tmp_path / "logdir"))
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, seed=0, **TINY)
    model.learn(128 * 3, callback=ProgressCSV())
    rows = read_progress(tmp_path / "logdir")
    assert len(rows) == 2 and {"train/tolerance", "rollout/ep_rew_mean"} <= set(rows[0])
    model.learn(128, callback=ProgressCSV(folder=str(tmp_path / "given")), reset_num_timesteps=False)
    assert (tmp_path / "given" / "progress.csv").is_file()


def _write_run(out, run_id: str, algo: str, env: str, seed: int, rows: list[dict]) -> None:
    import csv

    folder = out / "runs" / run_id
    folder.mkdir(parents=True)
    record = {"run_id": run_id, "algo": algo, "env": env, "variant": "default", "seed": seed}
    (folder / "final_eval.json").write_text(json.dumps(record))
    keys = sorted({key for row in rows for key in row})
    with open(folder / "progress.csv", "w", newline="") as file:
        writer = csv.DictWriter(file, keys)
        writer.writeheader()
        writer.writerows(rows)


def test_prediction_pairs_each_estimate_with_the_next_batchs_change(tmp_path, capsys):
    from sb3_softconstraint.tools.benchmark import main as benchmark_main

    rng = np.random.default_rng(0)
    expected_pairs = []
    for seed in (0, 1):
        mmd2 = rng.uniform(0.1, 0.3, size=12)
        predicted = rng.normal(0.0, 0.02, size=12)
        rows = []
        for k in range(12):
            row = {"train/mmd2": mmd2[k], "time/total_timesteps": 2048 * (k + 1)}
            if k == 4:  # the line search kept theta_k: nothing predicted, the change is noise
                row["train/is_line_search_success"] = 0.0
            else:
                row.update({"train/is_line_search_success": 1.0, "train/predicted_mmd2_change": predicted[k]})
                if k < 11:
                    expected_pairs.append((predicted[k], mmd2[k + 1] - mmd2[k]))
            rows.append(row)
            rows.append({"eval/mean_reward": 1.0, "time/total_timesteps": 2048 * (k + 1)})  # an evaluation's dump
        _write_run(tmp_path, f"softcon__Hopper-v5__default__s{seed}__1", "softcon", "Hopper-v5", seed, rows)
    _write_run(tmp_path, "pofd__Hopper-v5__default__s0__1", "pofd", "Hopper-v5", 0, [{"train/discriminator_accuracy": 0.5}])
    benchmark_main(["prediction", "--out", str(tmp_path)])
    (row,) = json.loads((tmp_path / "prediction.json").read_text())
    x, y = np.array(expected_pairs).T
    slope, intercept = np.polyfit(x, y, 1)
    b = row["predicted"]
    assert (row["algo"], row["seeds"], b["updates"]) == ("softcon", [0, 1], 20)
    assert b["slope"] == pytest.approx(slope, rel=1e-9) and b["intercept"] == pytest.approx(intercept, rel=1e-9)
    assert b["sign_agreement"] == sum((p > 0) == (r > 0) for p, r in expected_pairs) / 20
    assert b["overestimate"] == pytest.approx(x.mean() / y.mean(), rel=1e-9)
    assert b["slope_95"][0] <= b["slope"] <= b["slope_95"][1]
    assert row["no_step"]["updates"] == 2 and row["reweighted"] == {"updates": 0}
    assert "| softcon | Hopper-v5 | default | 2 | 20 |" in (tmp_path / "prediction.md").read_text()


def test_prediction_splits_bound_from_free_updates_and_measures_regression_on_the_violation(tmp_path):
    from sb3_softconstraint.tools.benchmark import main as benchmark_main

    rng = np.random.default_rng(1)
    n = 400
    violation = rng.normal(0.0, 0.05, size=n)
    bound = rng.random(n) < 0.5
    mmd2 = [0.2]
    rows = []
    for k in range(n):
        # a free update reverts 60% of its violation, a bound one all of it: known slopes on c of -0.6 and -1
        share = 1.0 if bound[k] else 0.6
        predicted = -violation[k] if bound[k] else rng.normal(0.0, 0.01)
        rows.append({"train/mmd2": mmd2[-1], "train/is_line_search_success": 1.0, "train/predicted_mmd2_change": predicted,
                     "train/constraint_violation": violation[k], "train/recovery": 0.0,
                     "train/lagrange_nu": 0.3 if bound[k] else 0.0, "time/total_timesteps": 2048 * (k + 1)})  # fmt: skip
        mmd2.append(mmd2[-1] - share * violation[k] + rng.normal(0.0, 1e-3))
    _write_run(tmp_path, "softcon__Hopper-v5__default__s0__1", "softcon", "Hopper-v5", 0, rows)
    benchmark_main(["prediction", "--out", str(tmp_path)])
    (row,) = json.loads((tmp_path / "prediction.json").read_text())
    last = n - 1  # the last update has no next batch
    free, tied = ~bound[:last], bound[:last]
    realised = np.diff(mmd2)[:last]
    assert row["bound"]["updates"] == tied.sum() and row["free"]["updates"] == free.sum()
    # against numpy's least squares on the same pairs
    assert row["free"]["violation_slope"] == pytest.approx(np.polyfit(violation[:last][free], realised[free], 1)[0])
    assert row["free"]["violation_slope"] == pytest.approx(-0.6, abs=0.02)
    assert row["bound"]["violation_slope"] == pytest.approx(-1.0, abs=0.02)
    assert row["bound"]["slope"] == pytest.approx(1.0, abs=0.02)
    low, high = row["free"]["violation_slope_95"]
    assert low < -0.6 < high
    table = (tmp_path / "prediction_split.md").read_text()
    assert f"| softcon | Hopper-v5 | default | {tied.sum()} |" in table


def test_varying_features_leave_out_what_the_demos_hold_constant(pendulum_demos):
    """Demos whose action is constant: the MMD^2 is the one of the observations alone (explicit sums)."""
    constant = Demonstrations(obs=pendulum_demos.obs, acts=np.full_like(pendulum_demos.acts, 2.0),
                              episode_starts=pendulum_demos.episode_starts)  # fmt: skip
    model = _checked_model(constant, demo_features="varying")
    obs = model.rollout_buffer.observations.reshape(-1, 3).astype(np.float64)
    demo_obs = constant.obs.astype(np.float64)
    center, scale = demo_obs.mean(0), demo_obs.std(0, ddof=1)
    expected = _weighted_mmd2((obs - center) / scale, (demo_obs - center) / scale, np.ones(128),
                              list(model.kernel_bandwidth_), True)  # fmt: skip
    assert model.logger.name_to_value["train/mmd2"] == pytest.approx(expected, rel=1e-5)

    ant = Demonstrations.load("Ant-v5")
    features = np.concatenate([ant.obs, ant.acts], axis=1)
    ant_model = SoftConstraintTRPO("MlpPolicy", "Ant-v5", demos="Ant-v5", demo_features="varying", **TINY)
    assert len(ant_model._varying_dims()) == int((features.std(0) > 0).sum()) == 59
    with pytest.raises(ValueError, match="demo_features must be None, 'varying' or a callable"):
        SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, demo_features="constant", **TINY)


def test_the_pathwise_term_is_the_gradient_of_mmd2_through_the_mean_actions(pendulum_demos, cartpole_demos):
    """With the states held, the gradient of the pathwise cost equals autograd's gradient of the (biased) MMD^2 of the
    pairs (s, mu_theta(s)) against the demos, through the mean actions only."""
    from stable_baselines3.common.utils import obs_as_tensor

    from sb3_softconstraint.common.mmd import mmd2

    model = _checked_model(pendulum_demos, agent_actions="mean", mmd_estimator="biased")
    obs = obs_as_tensor(model.rollout_buffer.flat_view("observations"), model.device)
    params = [param for name, param in model.policy.named_parameters() if "value" not in name]
    pathwise = th.autograd.grad(model._pathwise_cost(obs), params, allow_unused=True)
    mean, std = model._feature_standardiser
    points = (model._features(obs, model.policy.get_distribution(obs).mode()) - mean) / std
    direct = th.autograd.grad(mmd2(points, model._guidance_sample[1], model.kernel_bandwidth_, unbiased=False), params,
                              allow_unused=True)  # fmt: skip
    flat = [th.cat([g.flatten() for g in grads if g is not None]) for grads in (pathwise, direct)]
    assert flat[1].norm() > 0 and (flat[0] - flat[1]).norm() < 1e-6 * flat[1].norm()
    # b holds it: b with the pathwise term minus b without it, on the same batch, is its gradient over the actor
    model._fit_critics()
    with_path = model._linearise().b
    pathwise_cost = model._pathwise_cost
    model._pathwise_cost = lambda observations: th.zeros((), dtype=th.float64)
    without = model._linearise().b
    model._pathwise_cost = pathwise_cost
    grads = th.autograd.grad(model._pathwise_cost(obs), params, allow_unused=True)  # log_std moves no mean: None
    expected = th.cat([(th.zeros_like(p) if g is None else g).flatten() for g, p in zip(grads, params, strict=True)])
    assert expected.norm() > 0 and (with_path - without - expected).norm() < 1e-4 * expected.norm()
    with pytest.raises(ValueError, match="agent_actions='mean' needs Box actions"):
        SoftConstraintTRPO("MlpPolicy", "CartPole-v1", demos=cartpole_demos, agent_actions="mean", **TINY)


def test_pofd_sizes_its_discriminator_from_the_varying_features_and_loads_it(pendulum_demos, tmp_path):
    from sb3_softconstraint import POfD

    constant = Demonstrations(obs=pendulum_demos.obs, acts=np.full_like(pendulum_demos.acts, 2.0),
                              episode_starts=pendulum_demos.episode_starts)  # fmt: skip
    model = POfD("MlpPolicy", "Pendulum-v1", demos=constant, demo_features="varying", seed=0, **TINY)
    assert model.discriminator[0].in_features == 3  # the action is constant in the demos
    model.learn(256)
    model.save(tmp_path / "pofd")
    loaded = POfD.load(tmp_path / "pofd", env=make_vec_env("Pendulum-v1"))
    assert loaded.discriminator[0].in_features == 3
    loaded.set_demos(constant)
    loaded.learn(128)
