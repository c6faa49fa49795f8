"""Every public class has an explicit, typed and documented constructor, as SB3's do."""

import inspect
import io
import re

import docutils.core
import docutils.nodes
import docutils.parsers.rst.roles
import numpy as np
import pytest
import torch as th
from helpers import TINY
from sb3_contrib import TRPO

import sb3_softconstraint
from sb3_softconstraint import baselines, envs
from sb3_softconstraint.common.buffers import CostRolloutBuffer
from sb3_softconstraint.common.guided import DemoGuidedTRPO
from sb3_softconstraint.common.parameter_docs import SHARED_PARAMETERS, document_parameters
from sb3_softconstraint.common.policies import ObservationPrefix

PUBLIC_CLASSES = sorted(
    {
        obj
        for module in (sb3_softconstraint, baselines, envs)
        for obj in (getattr(module, name) for name in module.__all__)
        if inspect.isclass(obj)
    }
    | {DemoGuidedTRPO, CostRolloutBuffer, ObservationPrefix},
    key=lambda cls: cls.__name__,
)
ALGORITHMS = [cls for cls in PUBLIC_CLASSES if issubclass(cls, TRPO)]
#: TRPO parameters the demo-guided base sets itself (a CostRolloutBuffer with the cost discount and lambda)
FIXED_BY_BASE = {"rollout_buffer_class", "rollout_buffer_kwargs"}
TRPO_PARAMETERS = {
    name: param for name, param in inspect.signature(TRPO.__init__).parameters.items() if name not in {"self", *FIXED_BY_BASE}
}
#: the base's parameters of the policy step beyond TRPO's, which every algorithm shares
STEP_PARAMETERS = {"fvp_sub_sampling"}
#: the base's parameters beyond TRPO's, besides the demos, the feature map (which POfD shares) and the step's
MMD_PARAMETERS = [
    name
    for name in inspect.signature(DemoGuidedTRPO.__init__).parameters
    if name not in {*TRPO_PARAMETERS, *STEP_PARAMETERS, "self", "demos", "demo_features"}
]


def constructor_parameters(cls: type) -> dict[str, inspect.Parameter]:
    return dict(inspect.signature(cls).parameters)


def test_the_lists_cover_the_package():
    names = {cls.__name__ for cls in ALGORITHMS}
    assert names == {
        "AnnealedMMDPenaltyTRPO",
        "DemoGuidedTRPO",
        "MMDImitation",
        "MMDPenaltyTRPO",
        "POfD",
        "PretrainedTRPO",
        "SoftConstraintTRPO",
    }
    assert {"Demonstrations", "SparseReward", "SparseReturnLogger", "CostRolloutBuffer"} <= {
        c.__name__ for c in PUBLIC_CLASSES
    }
    assert MMD_PARAMETERS[0] == "bandwidth" and MMD_PARAMETERS[-1] == "center_cost"


@pytest.mark.parametrize("cls", PUBLIC_CLASSES, ids=lambda cls: cls.__name__)
def test_constructor_is_explicit_typed_and_documented(cls):
    params = constructor_parameters(cls)
    hidden = [name for name, param in params.items() if param.kind in (param.VAR_KEYWORD, param.VAR_POSITIONAL)]
    assert not hidden, f"{cls.__name__} hides parameters behind {hidden}"
    untyped = [name for name, param in params.items() if param.annotation is inspect.Parameter.empty]
    assert not untyped, f"{cls.__name__}: no type hint for {untyped}"
    doc = cls.__doc__ or ""
    undocumented = [name for name in params if f":param {name}:" not in doc]
    assert not undocumented, f"{cls.__name__}: no :param: entry for {undocumented}"


def _literal_role(name, rawtext, text, lineno, inliner, options=None, content=None):
    return [docutils.nodes.literal(rawtext, text)], []


@pytest.mark.parametrize("cls", PUBLIC_CLASSES, ids=lambda cls: cls.__name__)
def test_docstring_is_valid_restructuredtext(cls):
    # Sphinx's cross-reference roles, which plain docutils does not know, as literals.
    for role in ("class", "meth", "func", "data", "mod", "attr", "doc"):
        docutils.parsers.rst.roles.register_local_role(role, _literal_role)
    warnings = io.StringIO()
    docutils.core.publish_doctree(
        inspect.getdoc(cls), settings_overrides={"warning_stream": warnings, "report_level": 2, "halt_level": 5}
    )
    assert not warnings.getvalue(), warnings.getvalue()


@pytest.mark.parametrize("cls", ALGORITHMS, ids=lambda cls: cls.__name__)
def test_algorithms_take_demos_and_every_trpo_parameter_with_trpo_defaults(cls):
    params = constructor_parameters(cls)
    assert list(params)[:3] == ["policy", "env", "demos"] and params["demos"].default is None
    missing = [name for name in TRPO_PARAMETERS if name not in params]
    assert not missing, f"{cls.__name__} lacks TRPO's {missing}"
    assert not FIXED_BY_BASE & set(params)
    for name, trpo_param in TRPO_PARAMETERS.items():
        # load() builds the model from policy, env and device alone: every other parameter needs a default.
        if trpo_param.default is not inspect.Parameter.empty:
            assert params[name].default == trpo_param.default, (cls.__name__, name)


@pytest.mark.parametrize("cls", ALGORITHMS, ids=lambda cls: cls.__name__)
def test_shared_parameters_agree_with_the_base(cls):
    """A parameter of the base has the same default and type hint in every algorithm; the MMD ones are there
    exactly when the algorithm measures MMD."""
    base = constructor_parameters(DemoGuidedTRPO)
    params = constructor_parameters(cls)
    assert all(param.default is not inspect.Parameter.empty for name, param in params.items() if name not in ("policy", "env"))
    for name in set(base) & set(params):
        assert params[name].default == base[name].default, (cls.__name__, name)
        assert str(params[name].annotation) == str(base[name].annotation), (cls.__name__, name)
    assert (set(MMD_PARAMETERS) <= set(params)) is cls.uses_mmd
    assert not cls.uses_mmd or set(params) >= set(base)
    assert cls.uses_mmd or not set(MMD_PARAMETERS) & set(params)
    assert set(params) >= STEP_PARAMETERS


def test_own_defaults_are_kept():
    penalty = constructor_parameters(baselines.MMDPenaltyTRPO)
    annealed = constructor_parameters(baselines.AnnealedMMDPenaltyTRPO)
    assert penalty["penalty_schedule"].default == "constant" and annealed["penalty_schedule"].default == "exponential"
    assert {name: param.default for name, param in penalty.items() if name != "penalty_schedule"} == {
        name: param.default for name, param in annealed.items() if name != "penalty_schedule"
    }


ALGORITHMS_TO_BUILD = [cls for cls in ALGORITHMS if cls is not DemoGuidedTRPO]


@pytest.mark.parametrize("cls", ALGORITHMS_TO_BUILD, ids=lambda cls: cls.__name__)
def test_trpo_parameters_reach_the_model(cls, pendulum_demos):
    settings = {**TINY, "cg_max_steps": 7}
    model = cls("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, target_kl=0.02, sub_sampling_factor=2, gamma=0.9, **settings)
    assert (model.target_kl, model.cg_max_steps, model.sub_sampling_factor, model.gamma) == (0.02, 7, 2, 0.9)
    assert (model.n_steps, model.batch_size, model.n_critic_updates) == (128, 64, 2)
    assert model.policy.net_arch == [16, 16] and isinstance(model.rollout_buffer, CostRolloutBuffer)
    assert model._demo_data is not None and len(model._demo_data) == len(pendulum_demos)


def test_mmd_settings_reach_the_model_and_the_buffer(pendulum_demos):
    model = baselines.MMDImitation(
        "MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=2.0, cost_gamma=0.9, cost_gae_lambda=0.8, **TINY
    )
    assert model.bandwidth == 2.0 and (model.rollout_buffer.cost_gamma, model.rollout_buffer.cost_gae_lambda) == (0.9, 0.8)


@pytest.mark.parametrize("cls", [baselines.POfD, baselines.PretrainedTRPO], ids=lambda cls: cls.__name__)
def test_algorithms_without_mmd_refuse_its_settings(cls, pendulum_demos):
    with pytest.raises(TypeError, match="bandwidth"):
        cls("MlpPolicy", "Pendulum-v1", demos=pendulum_demos, bandwidth=1.0)


def test_cost_rollout_buffer_takes_rollout_buffers_parameters():
    from gymnasium import spaces

    box = spaces.Box(-1, 1, (2,), np.float32)
    buffer = CostRolloutBuffer(8, box, box, device="cpu", gae_lambda=0.9, gamma=0.8, n_envs=3, cost_gamma=0.7)
    assert (buffer.buffer_size, buffer.n_envs, buffer.gae_lambda, buffer.gamma, buffer.cost_gamma) == (8, 3, 0.9, 0.8, 0.7)
    assert buffer.device == th.device("cpu") and buffer.costs.shape == (8, 3)


def test_document_parameters_completes_and_checks_the_docstring():
    class Documented:
        """
        Summary.

        :param b: own text of b
            continued
        """

        def __init__(self, b: int, policy: str, target_kl: float = 0.01):
            pass

    doc = document_parameters(Documented).__doc__
    entries = [line.split(":")[1] for line in doc.splitlines() if line.startswith(":param ")]
    assert entries == ["param b", "param policy", "param target_kl"]
    assert ":param b: own text of b\n    continued\n" in doc and SHARED_PARAMETERS["target_kl"] in doc

    class Undocumented:
        """Summary."""

        def __init__(self, unknown: int):
            pass

    with pytest.raises(TypeError, match="unknown"):
        document_parameters(Undocumented)

    class Stale:
        """
        Summary.

        :param gone: no such parameter
        """

        def __init__(self, policy: str):
            pass

    with pytest.raises(TypeError, match="gone"):
        document_parameters(Stale)


def param_entries(doc: str) -> dict[str, list[str]]:
    """The ``:param name:`` entries of a docstring, each with its indented continuation lines, by name."""
    entries: dict[str, list[str]] = {}
    current = None
    for line in inspect.cleandoc(doc).splitlines():
        if line.startswith(":param "):
            current = line.split(":")[1].split()[-1]
            entries[current] = [line]
        elif current and line.startswith(" ") and line.strip():
            entries[current].append(line)
        else:
            current = None
    return entries


#: what a ``:param:`` entry says at most: what the parameter is, its unit and default, where the evidence lives
MAX_PARAM_LINES = 5


@pytest.mark.parametrize("cls", PUBLIC_CLASSES, ids=lambda cls: cls.__name__)
def test_param_entries_are_short_and_quote_no_measurement(cls):
    """Why a default was chosen and the measurements behind it belong on the docs page the entry links to."""
    entries = param_entries(cls.__doc__ or "")
    assert entries or not constructor_parameters(cls), f"{cls.__name__} documents no parameter"
    long = {name: len(lines) for name, lines in entries.items() if len(lines) > MAX_PARAM_LINES}
    assert not long, f"{cls.__name__}: :param: entries longer than {MAX_PARAM_LINES} lines: {long}"
    quoting = [name for name, lines in entries.items() if re.search(r"results/|measured|\bPhase \d", " ".join(lines))]
    assert not quoting, f"{cls.__name__}: :param: entries quoting measurements or results folders: {quoting}"


def test_param_entries_are_read_with_their_continuation_lines():
    doc = """
    Summary.

    :param a: one
        two
        three
    :param b: one

    :return: not a parameter
        still not
    """
    assert {name: len(lines) for name, lines in param_entries(doc).items()} == {"a": 3, "b": 1}
