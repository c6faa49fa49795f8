import os

import numpy as np
import pytest
import torch as th
from helpers import controller_demos

from sb3_softconstraint import Demonstrations

# Tiny networks on 2 cores: torch's intra-op threads only add contention.
th.set_num_threads(1)
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True)
def _isolated_cwd(tmp_path, monkeypatch):
    """Every test runs in its own directory, so logs and checkpoints never leak between tests."""
    monkeypatch.chdir(tmp_path)


@pytest.fixture(scope="module")
def pendulum_demos() -> Demonstrations:
    # An energy-pumping controller: torque along the angular velocity, saturated.
    return controller_demos("Pendulum-v1", 400, lambda obs: np.array([2.0 if obs[2] >= 0 else -2.0], dtype=np.float32))


@pytest.fixture(scope="module")
def cartpole_demos() -> Demonstrations:
    return controller_demos("CartPole-v1", 300, lambda obs: int(obs[2] + 0.5 * obs[3] > 0))
