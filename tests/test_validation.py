"""Bad constructor input fails at construction with the parameter's name; spaces the features cannot serve are refused;
the ``demo_features`` hook replaces x = [s, a] for the agent and the demos alike."""

import gymnasium as gym
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from helpers import TINY, csv_logged, read_progress
from sb3_contrib.trpo.policies import MultiInputPolicy

from sb3_softconstraint import (
    AnnealedMMDPenaltyTRPO,
    Demonstrations,
    MMDImitation,
    MMDPenaltyTRPO,
    POfD,
    PretrainedTRPO,
    SoftConstraintTRPO,
)

MMD_CLASSES = [SoftConstraintTRPO, MMDImitation, MMDPenaltyTRPO, AnnealedMMDPenaltyTRPO]
FEATURE_CLASSES = [*MMD_CLASSES, POfD]


@pytest.mark.parametrize("cls", MMD_CLASSES, ids=lambda cls: cls.__name__)
@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("bandwidth", 0.0),
        ("bandwidth", -1.0),
        ("bandwidth", float("inf")),
        ("bandwidth", []),
        ("bandwidth", [1.0, -2.0]),
        ("bandwidth", "median"),
        ("mmd_max_demo_samples", 1),
        ("mmd_max_demo_samples", 10.5),
        ("mmd_max_batch_samples", 0),
        ("cost_gamma", 0.0),
        ("cost_gamma", 1.5),
        ("cost_gae_lambda", -0.1),
        ("cost_gae_lambda", 1.01),
        ("cost_learning_rate", 0.0),
        ("demo_features", "first_dim"),
    ],
)
def test_mmd_parameters_are_checked_at_construction(cls, name, value, pendulum_demos):
    with pytest.raises(ValueError, match=name):
        cls("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, **{name: value}, **TINY)


@pytest.mark.parametrize(
    ("cls", "name", "value"),
    [
        (POfD, "pofd_coef", -0.1),
        (POfD, "discriminator_learning_rate", 0.0),
        (POfD, "discriminator_steps", 0),
        (PretrainedTRPO, "pretrain_epochs", -1),
        (PretrainedTRPO, "pretrain_learning_rate", 0.0),
    ],
)
def test_baseline_parameters_are_checked_at_construction(cls, name, value, pendulum_demos):
    with pytest.raises(ValueError, match=name):
        cls("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, **{name: value}, **TINY)


def test_numpy_bandwidths_and_boundary_values_are_accepted_and_train(pendulum_demos, tmp_path):
    """A numpy scalar (what a sweep or a config often hands over) is a bandwidth; cost_gamma = lambda = 1 is allowed."""
    model = SoftConstraintTRPO(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=np.float32(3.0), mmd_max_batch_samples=2,
        cost_gamma=1.0, cost_gae_lambda=1.0, seed=0, **TINY,
    )  # fmt: skip
    assert model.bandwidth == 3.0 and type(model.bandwidth) is float
    csv_logged(model, tmp_path)
    model.learn(256)
    assert float(read_progress(tmp_path)[-1]["train/kernel_bandwidth"]) == pytest.approx(3.0)
    listed = MMDImitation("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=np.array([1.0, 4.0]), **TINY)
    assert listed.bandwidth == [1.0, 4.0]


class DictObservations(gym.Env):
    observation_space = spaces.Dict({"x": spaces.Box(-1, 1, (2,)), "k": spaces.Discrete(3)})
    action_space = spaces.Box(-1, 1, (1,))

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.observation_space.sample(), {}

    def step(self, action):
        return self.observation_space.sample(), 0.0, False, False, {}


class Pixels(gym.Env):
    """36x36 grey images (NatureCNN's smallest input), channel first, a 1-d Box action; the reward is 0."""

    observation_space = spaces.Box(0, 255, (1, 36, 36), dtype=np.uint8)
    action_space = spaces.Box(-1, 1, (1,), dtype=np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return self._image(), {}

    def _image(self) -> np.ndarray:
        return np.full((1, 36, 36), (self.t * 7) % 256, dtype=np.uint8)

    def step(self, action):
        self.t += 1
        return self._image(), 0.0, False, self.t >= 20, {}


def pixel_demos(n: int = 40) -> Demonstrations:
    obs = np.stack([np.full((1, 36, 36), (t * 7) % 256, dtype=np.uint8) for t in range(n)])
    return Demonstrations(obs=obs, acts=np.full((n, 1), 0.5, dtype=np.float32), episode_starts=np.arange(n) % 20 == 0)


@pytest.mark.parametrize("cls", FEATURE_CLASSES, ids=lambda cls: cls.__name__)
def test_dict_observations_are_refused_with_the_fix(cls):
    assert "MultiInputPolicy" not in cls.policy_aliases
    with pytest.raises(ValueError, match="MultiInputPolicy"):
        cls("MlpPolicy", DictObservations(), **TINY)  # SB3's own check
    with pytest.raises(ValueError, match=r"Dict observation spaces \(MultiInputPolicy\).*FlattenObservation"):
        cls(MultiInputPolicy, DictObservations(), **TINY)


@pytest.mark.parametrize("cls", FEATURE_CLASSES, ids=lambda cls: cls.__name__)
def test_images_need_a_feature_map(cls):
    with pytest.raises(ValueError, match="raw pixels are meaningless.*demo_features"):
        cls("CnnPolicy", Pixels(), demos=pixel_demos(), **TINY)


def test_behaviour_cloning_takes_images_as_they_are():
    model = PretrainedTRPO("CnnPolicy", Pixels(), demos=pixel_demos(), pretrain_epochs=1, **TINY)
    assert model.uses_features is False


def test_a_feature_map_serves_images_end_to_end(tmp_path):
    """The hook sees float observations and clipped actions on the model's device, for the batch and the demos."""
    seen = []

    def brightness_and_action(obs: th.Tensor, acts: th.Tensor) -> th.Tensor:
        seen.append((obs.dtype, obs.shape[1:], float(acts.abs().max()), obs.device))
        return th.cat([obs.mean(dim=(1, 2, 3)).unsqueeze(1) / 255.0, acts], dim=1)

    model = SoftConstraintTRPO(
        "CnnPolicy", Pixels(), demos=pixel_demos(), demo_features=brightness_and_action, seed=0,
        n_steps=64, batch_size=32, n_critic_updates=1, cg_max_steps=3,
    )  # fmt: skip
    csv_logged(model, tmp_path)
    model.learn(128)
    assert read_progress(tmp_path), "no update ran"
    assert {entry[:2] for entry in seen} == {(th.float32, (1, 36, 36))}
    assert max(entry[2] for entry in seen) <= 1.0  # clipped to the action bounds
    assert {entry[3] for entry in seen} == {model.device}


def test_the_feature_map_decides_what_mmd_compares(pendulum_demos, tmp_path):
    """With a constant feature map every pair is the same point: the unbiased MMD^2 is exactly 0."""
    model = MMDImitation(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, demo_features=lambda obs, acts: th.ones(len(obs), 2), **TINY
    )
    csv_logged(model, tmp_path)
    model.learn(256)
    assert float(read_progress(tmp_path)[-1]["train/mmd2"]) == 0.0
    wrong = MMDImitation("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, demo_features=lambda obs, acts: obs[:, 0], **TINY)
    with pytest.raises(ValueError, match=r"demo_features must return a tensor of shape \(400, d\)"):
        wrong.learn(128)
