"""Device placement: every tensor the package makes lives on the model's device.

Two kinds of test. ``test_learn_on_device`` runs two updates of every demo-guided class on each device
there is (CPU always, ``"cuda"`` where ``th.cuda.is_available()``; the CUDA cases skip cleanly without
one): on a GPU machine it is the end-to-end check. ``test_no_tensor_without_device`` catches the same
mistakes on a CPU-only machine, where a CPU tensor meeting "CUDA" tensors cannot happen.
"""

import inspect
import sys
from pathlib import Path

import pytest
import torch as th
from helpers import DEVICES, GUIDED_CLASSES, TINY, actor_vector

import sb3_softconstraint

PACKAGE_DIR = str(Path(sb3_softconstraint.__file__).resolve().parent)


def tiny_model(cls, demos, device: str, seed: int = 0):
    """A tiny model of ``cls`` on Pendulum-v1 with the MMD caps active where the class takes them.

    400 demo pairs against a cap of 100, 128 batch pairs against a cap of 64, so that the subsampling
    paths run; POfD trains its discriminator on small minibatches and PretrainedTRPO clones for one epoch.
    """
    kwargs = dict(TINY, seed=seed, device=device)
    parameters = inspect.signature(cls).parameters
    extra = {
        "mmd_max_demo_samples": 100,
        "mmd_max_batch_samples": 64,
        "discriminator_batch_size": 32,
        "discriminator_steps": 2,
        "pretrain_epochs": 1,
    }
    kwargs.update({key: value for key, value in extra.items() if key in parameters})
    return cls("MlpPolicy", "Pendulum-v1", demos=demos, **kwargs)


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("cls", GUIDED_CLASSES, ids=lambda cls: cls.__name__)
def test_learn_on_device(cls, device, pendulum_demos):
    model = tiny_model(cls, pendulum_demos, device)
    assert model.device.type == device
    before = actor_vector(model).clone()
    model.learn(2 * TINY["n_steps"])
    assert model._n_updates == 2
    after = actor_vector(model)
    assert after.device.type == device
    assert th.isfinite(after).all()
    assert not th.equal(before, after)
    modules = [model.policy] + [getattr(model, name) for name in ("cost_critic", "discriminator") if hasattr(model, name)]
    for module in modules:
        assert all(param.device.type == device for param in module.parameters())


#: torch functions that create a tensor from data or from nothing, on the CPU unless told otherwise
FACTORIES = (
    "as_tensor",
    "tensor",
    "from_numpy",
    "zeros",
    "ones",
    "empty",
    "full",
    "arange",
    "randperm",
    "randint",
    "rand",
    "randn",
)


@pytest.mark.parametrize("cls", GUIDED_CLASSES, ids=lambda cls: cls.__name__)
def test_no_tensor_without_device(cls, pendulum_demos, monkeypatch):
    """No tensor is created in package code without an explicit ``device=`` (or off the model's device).

    On a CPU-only machine a device mix-up cannot fail: every tensor is on the CPU. So during ``learn()``
    (rollouts, POfD's discriminator, behaviour cloning, the MMD, critics and the update) every call of a
    torch factory (``th.as_tensor``, ``th.tensor``, ``th.from_numpy``, ``th.zeros``, ``th.randperm``, ...)
    is recorded, and those made from a file of ``sb3_softconstraint/`` that pass no ``device=`` (or give a
    tensor off ``model.device``) are errors: on a GPU they make a CPU tensor that then meets CUDA ones.
    ``th.from_numpy`` takes no device and is always an error there (use ``th.as_tensor(..., device=)``).
    The reported bug, ``th.as_tensor(buffer.flat_view("actions"))`` in ``_standardised_features``, is
    such a call. Calls from torch, SB3 and sb3-contrib (e.g. ``obs_as_tensor``, which passes the
    device) are not the package's and are not checked.
    """
    model = tiny_model(cls, pendulum_demos, "cpu")
    offences: list[str] = []

    def recording(name, original):
        def factory(*args, **kwargs):
            result = original(*args, **kwargs)
            caller = sys._getframe(1)
            filename = str(Path(caller.f_code.co_filename).resolve())
            if filename.startswith(PACKAGE_DIR):
                where = f"th.{name} at {Path(filename).name}:{caller.f_lineno} ({caller.f_code.co_name})"
                if "device" not in kwargs:
                    offences.append(f"{where}: no device=")
                elif isinstance(result, th.Tensor) and result.device != model.device:
                    offences.append(f"{where}: on {result.device}, the model is on {model.device}")
            return result

        return factory

    with monkeypatch.context() as patch:
        for name in FACTORIES:
            patch.setattr(th, name, recording(name, getattr(th, name)))
        model.learn(2 * TINY["n_steps"])
    assert model._n_updates == 2
    assert not offences, "\n".join(sorted(set(offences)))
