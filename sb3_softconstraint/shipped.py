"""The data this package ships: the paper's demonstrations (``demos/``) and the hyperparameter files (``hyperparams/``).

An installed wheel carries both as package data (``sb3_softconstraint/demos``, ``sb3_softconstraint/hyperparams``);
a checkout keeps them at its top level. Package data is looked up first, then the checkout, so the same code works
from a ``pip install`` and from a clone.

Shipped demonstrations have short handles that work from any folder::

    SoftConstraintTRPO("MlpPolicy", env, demos="Hopper-v5")            # the imperfect one-trajectory demo
    SoftConstraintTRPO("MlpPolicy", env, demos="Hopper-v5/expert")     # or shipped_demos("Hopper-v5", "expert")

The demonstrator policies that recorded them (``*_policy.zip``, ``*_vecnormalize.pkl``) are in the checkout and the
sdist only: they serve to replay or extend the demos, a development task that needs the checkout anyway, and would
double the wheel.
"""

from __future__ import annotations

import json
import os
from importlib import resources
from pathlib import Path
from typing import Any, Literal

#: the demonstration files of every shipped task, by kind (``<task>/<kind>.npz``)
DEMO_KINDS = ("imperfect", "imperfect_many", "expert")

_CHECKOUT = Path(__file__).resolve().parents[1]


def data_dir(name: Literal["demos", "hyperparams"]) -> Path:
    """The folder of shipped ``demos`` or ``hyperparams``: installed package data first, then the checkout.

    :param name: ``"demos"`` or ``"hyperparams"``
    :return: an existing folder
    :raises FileNotFoundError: neither the installed package nor a checkout holds it (a broken install)
    """
    if name not in ("demos", "hyperparams"):
        raise ValueError(f"unknown shipped data folder {name!r}: use 'demos' or 'hyperparams'")
    installed = Path(str(resources.files("sb3_softconstraint") / name))
    for folder in (installed, _CHECKOUT / name):
        if folder.is_dir():
            return folder
    raise FileNotFoundError(
        f"the shipped {name}/ folder is missing from {installed} and from {_CHECKOUT / name}: reinstall the package "
        "from a wheel or a clone (pip install .) so that its package data is installed"
    )


def shipped_tasks() -> list[str]:
    """The tasks with shipped demonstrations (folders of ``demos/`` holding a ``manifest.json``)."""
    return sorted(path.parent.name for path in data_dir("demos").glob("*/manifest.json"))


def shipped_demos(env_id: str, kind: str = "imperfect") -> Path:
    """The file of a shipped demonstration, for :meth:`~sb3_softconstraint.Demonstrations.load` or ``demos=``.

    :param env_id: a task of :func:`shipped_tasks`, e.g. ``"Hopper-v5"``
    :param kind: ``"imperfect"`` (one trajectory of an intermediate checkpoint, Table 1's "Demo"),
        ``"imperfect_many"`` (>= 5,000 pairs of that checkpoint) or ``"expert"`` (>= 5,000 pairs of the final policy)
    :return: the ``.npz`` file
    :raises ValueError: unknown task or kind
    """
    if kind not in DEMO_KINDS:
        raise ValueError(f"unknown demonstration kind {kind!r}: shipped kinds are {list(DEMO_KINDS)}")
    tasks = shipped_tasks()
    if env_id not in tasks:
        raise ValueError(f"no shipped demonstrations for {env_id!r}: shipped tasks are {tasks}")
    return data_dir("demos") / env_id / f"{kind}.npz"


def demo_handle(source: str | os.PathLike) -> str | None:
    """The handle ``"<task>/<kind>"`` that ``source`` names, or None when it names no shipped demonstration.

    Accepted: ``"<task>"`` (the imperfect demo), ``"<task>/<kind>"``, and the checkout-relative path
    ``"demos/<task>/<kind>.npz"`` of older hyperparameter files and saved models, when no such file exists in the
    working directory. A path to an existing file is never a handle.
    """
    text = os.fspath(source)
    if Path(text).exists():
        return None
    parts = Path(text).with_suffix("").parts if text.endswith(".npz") else Path(text).parts
    if parts and parts[0] == "demos":
        parts = parts[1:]
    if len(parts) == 1:
        parts = (parts[0], "imperfect")
    if len(parts) != 2 or parts[1] not in DEMO_KINDS:
        return None
    try:
        tasks = shipped_tasks()
    except FileNotFoundError:
        return None
    return f"{parts[0]}/{parts[1]}" if parts[0] in tasks else None


def resolve_demo_handle(handle: str) -> Path:
    """The file of a handle returned by :func:`demo_handle`."""
    env_id, kind = handle.split("/")
    return shipped_demos(env_id, kind)


def manifest(env_id: str) -> dict[str, Any]:
    """A shipped task's ``manifest.json``: returns, lengths, seeds, checkpoints and the commands that recorded it."""
    return json.loads((shipped_demos(env_id).parent / "manifest.json").read_text())


def calibration() -> dict[str, Any]:
    """``demos/calibration.json``: random-policy and sparse-reward PPO returns per task (the sparse thresholds)."""
    return json.loads((data_dir("demos") / "calibration.json").read_text())


def hyperparams_file(algo: str) -> Path | None:
    """The shipped rl-zoo3 hyperparameter file of ``algo`` (``hyperparams/<algo>.yml``), or None if none is shipped."""
    path = data_dir("hyperparams") / f"{algo}.yml"
    return path if path.is_file() else None
