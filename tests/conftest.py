import os

import pytest
import torch as th

# Tiny networks on 2 cores: torch's intra-op threads only add contention.
th.set_num_threads(1)
os.environ.setdefault("MUJOCO_GL", "egl")


@pytest.fixture(autouse=True)
def _isolated_cwd(tmp_path, monkeypatch):
    """Every test runs in its own directory, so logs and checkpoints never leak between tests."""
    monkeypatch.chdir(tmp_path)
