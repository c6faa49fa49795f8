"""The documentation of the constructor parameters the demo-guided algorithms share, written once.

Each algorithm's docstring documents its own parameters as ``:param name:``; :func:`document_parameters`
completes it with the entries of :data:`SHARED_PARAMETERS` for the other parameters of its constructor, in
signature order, so that ``help()`` and Sphinx autodoc list every parameter without six copies of the same text.
"""

import inspect
import re
import textwrap
from typing import TypeVar

ClassT = TypeVar("ClassT", bound=type)

#: ``:param:`` text of the parameters shared by the demo-guided algorithms (TRPO's and the MMD ones)
SHARED_PARAMETERS: dict[str, str] = {
    "policy": "the policy model (MlpPolicy, CnnPolicy, ...); the paper uses "
    "``policy_kwargs=dict(net_arch=[300, 400], activation_fn=th.nn.Tanh)`` (the default is SB3's 64x64)",
    "env": "the environment to learn from (if registered in Gymnasium, can be str)",
    "demos": 'the demonstrations: a shipped demo\'s handle (``"Hopper-v5"``, ``"Hopper-v5/expert"``), an ``.npz`` path, '
    '``"minari:<dataset-id>"`` or anything else :meth:`Demonstrations.load() <sb3_softconstraint.Demonstrations.load>` '
    "accepts. Only the reference is saved with the model: re-attach with ``load(path, env=env, demos=...)`` or "
    ":meth:`set_demos`. None: a model loaded only to predict",
    "demo_features": "optional map ``f(obs, acts) -> (n, d)`` tensor replacing the features x = [s, a] of the agent's and the "
    "demos' pairs (then standardised by the demos' statistics); needed for image observations "
    "(:doc:`/modules/softcon`, *An update*, step 1). None (default): x = [flat s, clipped or one-hot a]; "
    '``"varying"``: that x without the dimensions constant in the demonstrations',
    "learning_rate": "learning rate of the value critic (and of the MMD methods' cost critic unless "
    "``cost_learning_rate`` is set), a float or a schedule of the remaining progress (from 1 to 0)",
    "n_steps": "steps per environment per update (batch = n_steps * n_envs)",
    "batch_size": "minibatch size of the critic fits",
    "gamma": "discount factor of the reward",
    "cg_max_steps": "conjugate-gradient iterations of each solve with the Fisher matrix (H^-1 g, and H^-1 b for the "
    "MMD methods)",
    "cg_damping": "damping added to the Fisher-vector product",
    "line_search_shrinking_factor": "backtracking factor of the line search (``theta_k + factor^i * step``)",
    "line_search_max_iter": "points tried by the line search before theta_k is kept",
    "n_critic_updates": "epochs of each critic fit per update",
    "gae_lambda": "GAE lambda of the reward advantages",
    "use_sde": "whether to use generalized State Dependent Exploration (gSDE)",
    "sde_sample_freq": "sample a new gSDE noise matrix every n steps (-1: once per rollout)",
    "normalize_advantage": "normalise the reward advantages (as TRPO); the MMD methods' cost advantages are only "
    "centred so that b keeps MMD^2's units",
    "target_kl": "delta, the radius of the KL trust region",
    "sub_sampling_factor": "use every n-th pair of the batch in the policy step",
    "fvp_sub_sampling": "compute the Fisher-vector products of the conjugate gradient on every k-th pair of the "
    "(sub-sampled) batch, as the original TRPO code and OpenAI baselines do: about k times cheaper solves, the "
    "gradients g and b, the step's size and the line search's KL still on every pair. 1 (default): all pairs",
    "bandwidth": "sigma of the Gaussian kernel on the standardised features, a float or a list of floats (a sum of "
    'kernels). ``"demos"`` (default): the median heuristic on the demo features, at the first update, then fixed; '
    "None: the same on the first batch pooled with the demos (:doc:`/modules/softcon`, *The defaults*)",
    "mmd_estimator": '``"unbiased"`` (default) or ``"biased"`` estimator of MMD^2',
    "mmd_max_demo_samples": "at most this many demo pairs (resampled every update) enter MMD^2 and the witness; None for all",
    "mmd_max_batch_samples": "at most this many batch pairs enter MMD^2 and the witness (the cost is still evaluated "
    "at every pair); None for all",
    "cost_gamma": "discount factor of the cost returns, 0.99 by default (why: :doc:`/guide/departures`)",
    "cost_gae_lambda": "GAE lambda of the cost advantages (see ``cost_gamma``)",
    "cost_truncation_bootstrap": "add ``cost_gamma * V_c(terminal observation)`` to the cost of a step where a time "
    "limit cut the episode, as SB3 does for the reward; False (default): a truncation ends the cost returns as a "
    "termination does (:doc:`/guide/departures`)",
    "cost_critic_net_arch": "hidden layers of the cost critic (with the policy's activation); None: the policy's "
    "value network layout. Small by default: the witness is a smooth function and the cost-critic fit runs every "
    "update beside the value fit",
    "cost_learning_rate": "Adam learning rate of the cost critic; None: ``learning_rate``",
    "center_cost": "subtract the batch mean from the per-step cost 2 f(x_t): MMD^2's policy gradient is that of "
    "the centred cost, which is neutral to episode length (:doc:`/modules/softcon`, *An update*, step 3). "
    "False: the raw witness",
    "stats_window_size": "episodes averaged in the rollout logs",
    "tensorboard_log": "tensorboard log folder (None: no tensorboard)",
    "policy_kwargs": "extra arguments of the policy",
    "verbose": "0 silent, 1 info, 2 debug",
    "seed": "seed of the pseudo random generators",
    "device": "torch device (cpu, cuda, auto)",
    "_init_setup_model": "whether to build the networks at construction (``load()`` passes False)",
}

_ENTRY = re.compile(r":param (\w+):")


def _own_entries(lines: list[str], owner: str) -> dict[str, str]:
    """The ``:param name:`` entries of ``lines`` (each with its indented continuation lines), by name."""
    entries: dict[str, list[str]] = {}
    for line in lines:
        match = _ENTRY.match(line)
        if match:
            entries[match.group(1)] = [line]
        elif entries and (line.startswith(" ") or not line):
            entries[list(entries)[-1]].append(line)
        else:
            raise ValueError(f"{owner}: the :param: entries must close the docstring, found {line!r} after them")
    return {name: "\n".join(entry).rstrip() for name, entry in entries.items()}


def document_parameters(cls: ClassT) -> ClassT:
    """Complete ``cls``'s docstring with a ``:param:`` entry for each constructor parameter it does not document.

    The docstring's own entries (after its description) are kept, and may override a shared text; the entries
    are rewritten in signature order. Raises if a parameter has no text or an entry names no parameter.
    """
    lines = inspect.cleandoc(cls.__doc__ or "").splitlines()
    first = next((i for i, line in enumerate(lines) if _ENTRY.match(line)), len(lines))
    own = _own_entries(lines[first:], cls.__name__)
    names = [name for name in inspect.signature(cls.__init__).parameters if name != "self"]
    stale = sorted(set(own) - set(names))
    undocumented = [name for name in names if name not in own and name not in SHARED_PARAMETERS]
    if stale or undocumented:
        raise TypeError(f"{cls.__name__}: documented but not parameters {stale}, parameters without text {undocumented}")
    wrap = textwrap.TextWrapper(width=110, subsequent_indent="    ", break_long_words=False, break_on_hyphens=False)
    entries = [own.get(name) or "\n".join(wrap.wrap(f":param {name}: {SHARED_PARAMETERS[name]}")) for name in names]
    head = lines[:first]
    while head and not head[-1]:
        head.pop()
    cls.__doc__ = "\n".join([*head, "", *entries]) + "\n"
    return cls
