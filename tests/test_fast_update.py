"""The fast shared update (issue 26): batched Fisher products, one CG for v and w, Fisher sub-sampling, no host
syncs in the CG loop; each against sb3-contrib's own helpers as the independent reference."""

import copy

import pytest
import torch as th
from gymnasium import spaces
from helpers import GUIDED_CLASSES, TINY, collect_one_batch, controller_demos
from sb3_contrib import TRPO
from sb3_contrib.common.utils import conjugate_gradient_solver
from stable_baselines3.common.distributions import kl_divergence
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn
from torch.nn.utils import parameters_to_vector

from sb3_softconstraint import SoftConstraintTRPO
from sb3_softconstraint.baselines import AnnealedMMDPenaltyTRPO, MMDImitation, MMDPenaltyTRPO, POfD, PretrainedTRPO
from sb3_softconstraint.common.fisher import CG_START_SCALE, AutogradFisher, MlpFisher, batched_conjugate_gradient
from sb3_softconstraint.common.guided import DemoGuidedTRPO, actor_parameters

ENVS = {"box": "Pendulum-v1", "discrete": "CartPole-v1"}


def demos_for(env_id: str):
    if env_id == "CartPole-v1":
        return controller_demos(env_id, 300, lambda obs: int(obs[2] + obs[3] > 0))
    return controller_demos(env_id, 300, lambda obs: [-2.0 * obs[2]])


def reference_fisher(model: TRPO, obs: th.Tensor):
    """sb3-contrib's damped product at theta_k on ``obs``, as its train() builds it."""
    with th.no_grad():
        old = copy.copy(model.policy.get_distribution(obs))
    kl = kl_divergence(model.policy.get_distribution(obs), old).mean()
    params, _, grad_kl, _ = model._compute_actor_grad(kl, kl)
    return params, old, lambda vector: model.hessian_vector_product(params, grad_kl, vector)


@pytest.mark.parametrize("share", [True, False], ids=["shared", "separate_extractors"])
@pytest.mark.parametrize("space", sorted(ENVS))
@pytest.mark.parametrize("net_arch", [[16, 16], [], [32]])
def test_mlp_fisher_equals_sb3_contribs_hessian_vector_product(space, net_arch, share):
    # Small damping, so that the comparison is of the Fisher part.
    policy_kwargs = dict(net_arch=net_arch, share_features_extractor=share)
    model = TRPO("MlpPolicy", ENVS[space], seed=0, cg_damping=1e-3, policy_kwargs=policy_kwargs)
    with th.no_grad():  # away from the initialisation's zero biases, log_std, small last layer
        for param in model.policy.parameters():
            param.add_(0.3 * th.randn_like(param))
    obs = th.randn(257, *model.observation_space.shape)
    params, old, hvp = reference_fisher(model, obs)
    assert MlpFisher.supports(model.policy, params)
    fisher = MlpFisher(model.policy, params, obs, old, damping=1e-3)
    vectors = th.randn(3, sum(p.numel() for p in params))
    products = fisher(vectors)
    for vector, product in zip(vectors, products, strict=True):
        expected = hvp(vector)
        assert (expected - 1e-3 * vector).norm() > 1e-2 * vector.norm()  # the Fisher part dominates
        assert (product - expected).norm() <= 1e-5 * expected.norm()
    # One vector alone gives the same as within the block.
    assert th.allclose(fisher(vectors[1:2])[0], products[1], rtol=1e-6, atol=1e-6)


def test_autograd_fisher_is_sb3_contribs_product_and_used_with_gsde():
    model = TRPO("MlpPolicy", "Pendulum-v1", seed=0, use_sde=True, policy_kwargs=dict(net_arch=[16]))
    obs = th.randn(64, 3)
    params, _, hvp = reference_fisher(model, obs)
    assert not MlpFisher.supports(model.policy, params)
    with th.no_grad():
        old = copy.copy(model.policy.get_distribution(obs))
    kl = kl_divergence(model.policy.get_distribution(obs), old).mean()
    fisher = AutogradFisher(model.hessian_vector_product, list(model.policy.named_parameters()), kl)
    vectors = th.randn(2, sum(p.numel() for p in params))
    for vector, product in zip(vectors, fisher(vectors), strict=True):
        assert th.allclose(product, hvp(vector), rtol=1e-6, atol=1e-7)


class LinearFeatures(BaseFeaturesExtractor):
    """A features extractor with parameters (a tanh layer): the actor's and the critic's are separate networks
    with ``share_features_extractor=False``."""

    def __init__(self, observation_space: spaces.Box, features_dim: int = 8):
        super().__init__(observation_space, features_dim)
        self.layer = nn.Sequential(nn.Linear(observation_space.shape[0], features_dim), nn.Tanh())

    def forward(self, observations: th.Tensor) -> th.Tensor:
        return self.layer(observations)


@pytest.mark.parametrize("space", sorted(ENVS))
def test_separate_extractors_with_parameters_step_sb3_contribs_actor(space):
    """The trust region moves what sb3-contrib's TRPO moves (the actor's extractor, not the critic's), with its
    Fisher product; the critic fit trains the critic's own extractor."""
    policy_kwargs = dict(net_arch=[16], features_extractor_class=LinearFeatures, share_features_extractor=False)
    model = SoftConstraintTRPO(
        "MlpPolicy", ENVS[space], demos=demos_for(ENVS[space]), seed=0, **{**TINY, "policy_kwargs": policy_kwargs}
    )
    obs = th.randn(64, *model.observation_space.shape)
    params, old, hvp = reference_fisher(model, obs)
    assert [id(param) for param in actor_parameters(model.policy)] == [id(param) for param in params]
    kl = kl_divergence(model.policy.get_distribution(obs), old).mean()
    fisher = model._fisher_products(obs, old, kl)
    assert isinstance(fisher, AutogradFisher)
    vectors = th.randn(2, sum(p.numel() for p in params))
    for vector, product in zip(vectors, fisher(vectors), strict=True):
        assert th.allclose(product, hvp(vector), rtol=1e-6, atol=1e-7)

    extractors = {name: model.policy.get_submodule(name) for name in ("pi_features_extractor", "vf_features_extractor")}
    before = {name: parameters_to_vector(module.parameters()).clone() for name, module in extractors.items()}
    model.learn(2 * TINY["n_steps"])
    for name, module in extractors.items():
        assert not th.equal(before[name], parameters_to_vector(module.parameters())), name


@pytest.mark.parametrize("cls", GUIDED_CLASSES, ids=lambda cls: cls.__name__)
@pytest.mark.parametrize("space", sorted(ENVS))
def test_separate_extractors_train_as_the_shared_one(cls, space):
    """``share_features_extractor=False`` with SB3's parameter-free extractor is the same function as the shared
    one: every demo-guided class trains with it, to the same parameters bit for bit."""
    env_id = ENVS[space]
    extra = dict(penalty_coef=1.0) if cls in (MMDPenaltyTRPO, AnnealedMMDPenaltyTRPO) else {}
    extra |= dict(pretrain_epochs=1) if cls is PretrainedTRPO else {}
    trained = []
    for share in (True, False):
        policy_kwargs = dict(net_arch=[16, 16], share_features_extractor=share)
        model = cls("MlpPolicy", env_id, demos=demos_for(env_id), seed=1, **{**TINY, "policy_kwargs": policy_kwargs}, **extra)
        assert model.policy.share_features_extractor is share
        initial = parameters_to_vector(model.policy.parameters()).clone()
        model.learn(2 * TINY["n_steps"])
        assert model._n_updates == 2
        trained.append(parameters_to_vector(model.policy.parameters()))
        assert not th.equal(initial, trained[-1])
    assert th.equal(*trained)


def test_batched_cg_is_sb3_contribs_cg_on_each_row():
    generator = th.Generator().manual_seed(0)
    basis = th.randn(40, 40, generator=generator, dtype=th.float64)
    matrix = basis @ basis.T / 40 + 0.1 * th.eye(40, dtype=th.float64)
    rhs = th.randn(3, 40, generator=generator, dtype=th.float64)
    rhs[2] = 1e-7 * rhs[2]  # converged at the start: frozen, as the reference returns its start
    for max_iter in (1, 5, 60):
        th.manual_seed(1)
        expected = [conjugate_gradient_solver(lambda x: matrix @ x, row, max_iter=max_iter) for row in rhs]
        th.manual_seed(1)
        start = th.stack([CG_START_SCALE * th.randn_like(row) for row in rhs])
        for early_exit in (True, False):
            solution = batched_conjugate_gradient(lambda block: block @ matrix, rhs, start, max_iter, early_exit=early_exit)
            for row, reference in zip(solution, expected, strict=True):
                assert (row - reference).norm() <= 1e-6 * reference.norm()


def test_cg_loop_waits_for_no_host_read(monkeypatch):
    """The accelerator path (early_exit=False) reads nothing back to the host inside the loop."""
    matrix = th.eye(8) * 2.0
    reads = []
    for name in ("item", "__bool__", "__float__", "__int__", "tolist", "numpy", "cpu"):
        original = getattr(th.Tensor, name)

        def spy(self, *args, _original=original, _name=name, **kwargs):
            reads.append(_name)
            return _original(self, *args, **kwargs)

        monkeypatch.setattr(th.Tensor, name, spy)
    batched_conjugate_gradient(lambda block: block @ matrix, th.ones(2, 8), th.zeros(2, 8), 10, early_exit=False)
    assert reads == []
    batched_conjugate_gradient(lambda block: block @ matrix, th.ones(2, 8), th.zeros(2, 8), 10, early_exit=True)
    assert reads  # the spy works: the CPU path reads its convergence flag


def present_linearisation_solve(model: DemoGuidedTRPO):
    """The solver path before issue 26, kept as the reference: sb3-contrib's HVP and CG, one solve per vector."""

    def solve(problem):
        params = problem.actor_params
        # The whole batch (TINY does not sub-sample), after get() has flattened it; the order does not matter.
        data = th.as_tensor(model.rollout_buffer.observations, device=model.device)
        with th.no_grad():
            old = copy.copy(model.policy.get_distribution(data))
        kl = kl_divergence(model.policy.get_distribution(data), old).mean()
        _, _, grad_kl, _ = model._compute_actor_grad(kl, kl)
        hvp = lambda vector: model.hessian_vector_product(params, grad_kl, vector)  # noqa: E731
        problem.solve = lambda vector: (
            th.stack([conjugate_gradient_solver(hvp, row, max_iter=model.cg_max_steps) for row in vector])
            if vector.ndim == 2
            else conjugate_gradient_solver(hvp, vector, max_iter=model.cg_max_steps)
        ).detach()
        problem.fisher_product = lambda vector: hvp(vector).detach()
        return problem

    return solve


@pytest.mark.parametrize("cls", GUIDED_CLASSES, ids=lambda cls: cls.__name__)
@pytest.mark.parametrize("space", sorted(ENVS))
def test_one_update_equals_the_present_solver_path(cls, space):
    """Same batch, same seed: the actor after the step equals that of sb3-contrib's HVP + CG run per vector."""
    env_id = ENVS[space]
    extra = dict(penalty_coef=1.0) if cls in (MMDPenaltyTRPO, AnnealedMMDPenaltyTRPO) else {}
    extra |= dict(pretrain_epochs=1) if cls is PretrainedTRPO else {}
    settings = dict(TINY, cg_max_steps=8)
    steps = []
    for fast in (True, False):
        model = cls("MlpPolicy", env_id, demos=demos_for(env_id), seed=3, **settings, **extra)
        if cls is PretrainedTRPO:
            model.learn(0)
        collect_one_batch(model)
        before = th.cat([p.detach().flatten() for n, p in model.policy.named_parameters() if "value" not in n]).clone()
        if not fast:
            linearise = model._linearise
            reference = present_linearisation_solve(model)
            model._linearise = lambda reference=reference, linearise=linearise: reference(linearise())
        th.manual_seed(7)
        model.train()
        after = th.cat([p.detach().flatten() for n, p in model.policy.named_parameters() if "value" not in n])
        steps.append(after - before)
    fast_step, reference_step = steps
    assert reference_step.norm() > 0
    assert (fast_step - reference_step).norm() <= 1e-4 * reference_step.norm()


def test_fvp_sub_sampling_uses_every_kth_pair():
    """fvp_sub_sampling=k: the products are sb3-contrib's on obs[::k]; off (k=1) by default; checked at construction."""
    demos = demos_for("Pendulum-v1")
    model = SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=demos, seed=0, fvp_sub_sampling=3, **TINY)
    assert SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=demos, **TINY).fvp_sub_sampling == 1
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="fvp_sub_sampling"):
            SoftConstraintTRPO("MlpPolicy", "Pendulum-v1", demos=demos, fvp_sub_sampling=bad, **TINY)
    obs = th.randn(100, 3)
    with th.no_grad():
        old = copy.copy(model.policy.get_distribution(obs))
    kl = kl_divergence(model.policy.get_distribution(obs), old).mean()
    fisher = model._fisher_products(obs, old, kl)
    params, _, hvp = reference_fisher(model, obs[::3])
    _, _, hvp_all = reference_fisher(model, obs)
    vector = th.randn(1, sum(p.numel() for p in params))
    assert (fisher(vector)[0] - hvp(vector[0])).norm() <= 1e-5 * hvp(vector[0]).norm()
    assert (fisher(vector)[0] - hvp_all(vector[0])).norm() > 1e-3 * hvp_all(vector[0]).norm()
    # The gradients still see every pair: a whole update runs and moves the actor.
    collect_one_batch(model)
    before = th.cat([p.detach().flatten() for p in params]).clone()
    model.train()
    assert not th.equal(before, th.cat([p.detach().flatten() for p in params]))


def test_softcon_solves_v_and_w_in_one_batched_solve(monkeypatch):
    """Methods that need v and w share one CG; those that need one solve pay for one."""
    calls = []
    original = batched_conjugate_gradient

    def spy(products, rhs, *args, **kwargs):
        calls.append(len(rhs))
        return original(products, rhs, *args, **kwargs)

    monkeypatch.setattr("sb3_softconstraint.common.guided.batched_conjugate_gradient", spy)
    for cls, expected in ((SoftConstraintTRPO, [2]), (MMDPenaltyTRPO, [1]), (MMDImitation, [1]), (POfD, [1])):
        calls.clear()
        model = cls("MlpPolicy", "Pendulum-v1", demos=demos_for("Pendulum-v1"), seed=0, **TINY)
        model._rollout_has_reward = True
        collect_one_batch(model)
        model.train()
        assert calls == expected, cls.__name__
