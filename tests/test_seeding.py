"""Seeding: the package's own random draws come from generators seeded from the model's seed.

Demo and batch subsampling (the MMD caps), the median heuristic, the critic minibatches, POfD's
discriminator minibatches and the behaviour-cloning order draw from ``model._numpy_rng`` and
``model._torch_rng`` (on the model's device), never from numpy's or torch's global state. SB3 itself
still draws from the global state (the actions of a rollout, and sb3-contrib's
``conjugate_gradient_solver``, which starts from ``1e-4 * randn_like(b)``); ``set_random_seed`` seeds it.
"""

import itertools

import numpy as np
import pytest
import torch as th
from helpers import DEVICES, GUIDED_CLASSES, TINY, controller_demos
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.utils import set_random_seed

from sb3_softconstraint import (
    MMDImitation,
    POfD,
    PretrainedTRPO,
    SoftConstraintTRPO,
)
from sb3_softconstraint.common import guided
from sb3_softconstraint.common.fisher import CG_START_SCALE

#: more demo pairs than the demo cap, more batch pairs (TINY's 128) than the batch cap, and a pooled
#: sample (1100 + 64) above the median heuristic's 1000 points: every subsampling path draws
N_DEMOS, DEMO_CAP, BATCH_CAP = 1200, 1100, 64


@pytest.fixture(scope="module")
def many_demos():
    return controller_demos("Pendulum-v1", N_DEMOS, lambda obs: np.array([2.0 if obs[2] >= 0 else -2.0], dtype=np.float32))


def capped_model(cls, demos, seed, device="cpu"):
    kwargs = dict(TINY, seed=seed, device=device)
    if cls.uses_mmd:
        kwargs.update(mmd_max_demo_samples=DEMO_CAP, mmd_max_batch_samples=BATCH_CAP)
    if cls is POfD:
        kwargs.update(discriminator_batch_size=32, discriminator_steps=3)
    if cls is PretrainedTRPO:
        kwargs.update(pretrain_epochs=2)
    return cls("MlpPolicy", "Pendulum-v1", demos=demos, **kwargs)


def global_state():
    return np.random.get_state(), th.get_rng_state()


def restore(state) -> None:
    np.random.set_state(state[0])
    th.set_rng_state(state[1])


def disturb(n: int) -> None:
    for _ in range(n):
        np.random.rand()
        th.rand(1)


class DisturbOutsideRollouts(BaseCallback):
    """Rollouts see the global RNG of an undisturbed run; everything else (BC, POfD, train()) a disturbed one.

    SB3 samples the rollout's actions from torch's global RNG, so disturbing it before a rollout would
    change the batch whatever the package does. This callback restores, at each rollout's start, the
    state saved before the disturbance, and disturbs it again (``n`` draws) at each rollout's end: only
    the package's own draws can then see the difference.
    """

    def __init__(self, n: int, saved):
        super().__init__()
        self.n, self.saved = n, saved

    def _on_step(self) -> bool:
        return True

    def _on_rollout_start(self) -> None:
        restore(self.saved)

    def _on_rollout_end(self) -> None:
        self.saved = global_state()
        disturb(self.n)


@pytest.fixture
def pinned_cg(monkeypatch):
    """sb3-contrib's CG starts from a random vector of torch's global RNG (REFERENCES.md); pin it.

    It is SB3's draw, not the package's: SB3 seeds it through ``set_random_seed``, and the package keeps it
    (its steps are then those of sb3-contrib TRPO on the same seed, tests/helpers.py). Here it must not
    see the disturbance, so each solve runs on a forked RNG from a fixed seed, leaving the global state as
    it was. The start is drawn (from the global generator) before the solve; the pinned solve replaces it.
    """
    solver = guided.batched_conjugate_gradient

    def pinned(fisher_products, rhs, x0, *args, **kwargs):
        generator = th.Generator(device=x0.device).manual_seed(0)
        x0 = CG_START_SCALE * th.randn(x0.shape, generator=generator, device=x0.device, dtype=x0.dtype)
        return solver(fisher_products, rhs, x0, *args, **kwargs)

    monkeypatch.setattr(guided, "batched_conjugate_gradient", pinned)


def learned_state(cls, demos, seed: int, n_disturb: int) -> dict[str, th.Tensor]:
    model = capped_model(cls, demos, seed)
    saved = global_state()
    disturb(n_disturb)
    model.learn(2 * TINY["n_steps"], callback=DisturbOutsideRollouts(n_disturb, saved))
    assert model._n_updates == 2
    state = {f"policy.{key}": value.clone() for key, value in model.policy.state_dict().items()}
    for name in ("cost_critic", "discriminator"):
        if hasattr(model, name):
            state.update({f"{name}.{key}": value.clone() for key, value in getattr(model, name).state_dict().items()})
    return state


@pytest.mark.parametrize("cls", GUIDED_CLASSES, ids=lambda cls: cls.__name__)
def test_same_seed_same_parameters_whatever_the_global_rng(cls, many_demos, pinned_cg):
    """Two runs of one seed, the global RNGs disturbed differently outside the rollouts: identical models.

    The caps are active (1200 demo pairs over a cap of 1100, 128 batch pairs over 64, 1164 pooled points
    over the median heuristic's 1000), so subsampling, the bandwidth, the critic minibatches, POfD's
    minibatches and BC's order all draw; with any of them on the global state the models differ.
    """
    first = learned_state(cls, many_demos, seed=3, n_disturb=1)
    second = learned_state(cls, many_demos, seed=3, n_disturb=5)
    assert first.keys() == second.keys()
    differing = [key for key in first if not th.equal(first[key], second[key])]
    assert not differing


@pytest.mark.parametrize("device", DEVICES)
def test_subsamples_follow_the_seed(device, many_demos):
    features = th.arange(500.0, device=device)[:, None]

    disturbances = itertools.count(1)

    def draws(model) -> th.Tensor:
        disturb(next(disturbances))
        return th.cat([model._subsample(features, 50), model._subsample(features, 50)])

    first = draws(capped_model(SoftConstraintTRPO, many_demos, seed=0, device=device))
    assert first.device == features.device
    assert len(first[:50].unique()) == 50  # without replacement
    assert th.equal(first, draws(capped_model(SoftConstraintTRPO, many_demos, seed=0, device=device)))
    assert not th.equal(first, draws(capped_model(SoftConstraintTRPO, many_demos, seed=1, device=device)))
    # No cap, or a cap above the sample: everything, unshuffled.
    model = capped_model(SoftConstraintTRPO, many_demos, seed=0, device=device)
    assert th.equal(model._subsample(features, None), features)
    assert th.equal(model._subsample(features, 500), features)


@pytest.mark.parametrize("device", DEVICES)
def test_generators_on_the_model_device(device, many_demos):
    model = capped_model(SoftConstraintTRPO, many_demos, seed=0, device=device)
    assert model._torch_rng.device.type == model.device.type == device
    assert isinstance(model._numpy_rng, np.random.Generator)


def test_unseeded_models_follow_sb3_seeding(many_demos):
    """seed=None: the generators are seeded from numpy's global state at construction, so a run is
    reproducible after SB3's ``set_random_seed``; ``model.set_random_seed(s)`` reseeds them as ``seed=s``."""
    features = th.arange(500.0)[:, None]
    subsamples = []
    for _ in range(2):
        set_random_seed(7)
        subsamples.append(capped_model(MMDImitation, many_demos, seed=None)._subsample(features, 50))
    assert th.equal(*subsamples)
    model = capped_model(MMDImitation, many_demos, seed=None)
    assert not th.equal(model._subsample(features, 50), subsamples[0])
    model.set_random_seed(4)
    assert th.equal(model._subsample(features, 50), capped_model(MMDImitation, many_demos, seed=4)._subsample(features, 50))
    assert model._numpy_rng.integers(1 << 30) == capped_model(MMDImitation, many_demos, seed=4)._numpy_rng.integers(1 << 30)


def test_generators_survive_save_and_load(many_demos, tmp_path):
    """A loaded model's generators are seeded again from its seed (they are not saved)."""
    features = th.arange(500.0)[:, None]
    expected = capped_model(SoftConstraintTRPO, many_demos, seed=2)._subsample(features, 50)
    model = capped_model(SoftConstraintTRPO, many_demos, seed=2)
    model.save(tmp_path / "model")
    loaded = SoftConstraintTRPO.load(tmp_path / "model", env=model.get_env(), demos=many_demos)
    disturb(3)
    assert th.equal(loaded._subsample(features, 50), expected)
