"""Base class of the demo-guided TRPO algorithms.

Everything the paper's method and its MMD baselines share lives here: the demonstrations and
their features, the MMD^2 of each batch against them, the per-step cost 2 f (f the witness
function) with its own critic and GAE, the linearisation of the update (g, b and the
Fisher products through sb3-contrib's TRPO helpers), the backtracking line search and the
diagnostics. A subclass only says which step to take from the linearised problem
(:meth:`DemoGuidedTRPO._choose_step`) and what to do after it.
"""

import copy
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property, partial
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import torch as th
from gymnasium import spaces
from sb3_contrib import TRPO
from sb3_contrib.common.utils import flat_grad
from sb3_contrib.trpo.policies import CnnPolicy, MlpPolicy
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.distributions import Distribution, kl_divergence
from stable_baselines3.common.policies import ActorCriticPolicy, BasePolicy
from stable_baselines3.common.preprocessing import is_image_space, preprocess_obs
from stable_baselines3.common.torch_layers import create_mlp
from stable_baselines3.common.type_aliases import GymEnv, Schedule
from stable_baselines3.common.utils import explained_variance, obs_as_tensor
from stable_baselines3.common.vec_env import VecEnv
from torch import nn
from torch.nn import functional as F

from sb3_softconstraint import shipped
from sb3_softconstraint.common.buffers import CostRolloutBuffer
from sb3_softconstraint.common.demos import Demonstrations
from sb3_softconstraint.common.fisher import CG_START_SCALE, AutogradFisher, MlpFisher, batched_conjugate_gradient
from sb3_softconstraint.common.mmd import ReweightedMMD2, median_bandwidth, mmd2, witness
from sb3_softconstraint.common.parameter_docs import document_parameters
from sb3_softconstraint.common.rollouts import has_lean_forward, rollout_forward
from sb3_softconstraint.common.trust_region import ROUNDOFF_RTOL, line_search_accepts

DemoSource = Demonstrations | str | Any
#: a feature map (obs, acts) -> features of shape (n, d), applied to the agent's and the demos' pairs alike, or
#: VARYING_FEATURES
DemoFeatures = Callable[[th.Tensor, th.Tensor], th.Tensor] | str
#: ``demo_features`` that keeps of x = [s, a] the dimensions the demonstrations vary (not constant in them)
VARYING_FEATURES = "varying"


def _check_cap(name: str, value: Any) -> None:
    if value is not None and (isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 2):
        raise ValueError(f"{name} must be None (all pairs) or an integer >= 2 (MMD^2 needs two pairs), got {value!r}")


def _check_unit_interval(name: str, value: Any) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer) or not 0 < value <= 1:
        raise ValueError(f"{name} must be in (0, 1], got {value!r}")


#: ``bandwidth`` values that name a rule instead of a sigma: None (the median heuristic on the first update's pooled
#: features) and ``"demos"`` (the median heuristic on the demo features alone)
BANDWIDTH_RULES = (None, "demos")
#: at most this many demo pairs, drawn once with a fixed seed, enter the statistics computed from the demos alone
#: (``bandwidth="demos"``, SoftConstraintTRPO's ``tolerance_scale="demos"``), so that they depend on the demos only
DEMO_REFERENCE_SAMPLES = 1000
DEMO_REFERENCE_SEED = 0


def checked_bandwidth(bandwidth: Any) -> float | list[float] | str | None:
    """``bandwidth`` as the update reads it (None, "demos", a float or a list of floats), or a ValueError naming the fix."""
    if bandwidth is None or (isinstance(bandwidth, str) and bandwidth in BANDWIDTH_RULES):
        return bandwidth
    if isinstance(bandwidth, str):
        raise ValueError(
            f"bandwidth must be None (median heuristic on the first batch and the demos), 'demos' (median heuristic on "
            f"the demos alone), a positive finite float or a list of them, got the string {bandwidth!r}"
        )
    values = bandwidth if isinstance(bandwidth, Sequence) and not isinstance(bandwidth, str) else [bandwidth]
    if isinstance(bandwidth, np.ndarray):
        values = bandwidth.reshape(-1).tolist()
    if len(values) == 0:
        raise ValueError("bandwidth is an empty list: give one sigma or several (a sum of kernels), or None for the median")
    floats = []
    for value in values:
        if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating) or not 0 < value < np.inf:
            raise ValueError(
                f"bandwidth must be None (median heuristic), a positive finite float or a list of them, got {bandwidth!r}"
            )
        floats.append(float(value))
    single = not (isinstance(bandwidth, Sequence | np.ndarray) and not isinstance(bandwidth, str))
    return floats[0] if single else floats


@dataclass
class LinearisedProblem:
    """The quantities of the linearised update at theta_k (paper eq. approx_objective).

    ``g`` and ``b`` are the gradients of the reward and cost surrogates over the actor parameters;
    ``fisher_product(x)`` is sb3-contrib's damped Fisher-vector product H x and ``solve(x)`` is H^-1 x by
    conjugate gradient on it, for one vector or for each row of a (k, n) block in one batched solve.
    ``v = H^-1 g`` and ``w = H^-1 b`` are solved on first use, so an algorithm pays only for the
    solves it needs; one that needs both calls :meth:`solve_v_and_w` first, which shares each Fisher product
    between the two. ``evaluate()`` returns, at the current actor parameters, the change of the
    reward surrogate, the change of the cost surrogate (the predicted change of MMD^2) and the
    mean KL to theta_k.
    """

    actor_params: list[nn.Parameter]
    g: th.Tensor
    b: th.Tensor
    solve: Callable[[th.Tensor], th.Tensor]
    fisher_product: Callable[[th.Tensor], th.Tensor]
    evaluate: Callable[[], tuple[float, float, float]]
    has_reward: bool

    @cached_property
    def v(self) -> th.Tensor:
        return self.solve(self.g) if self.has_reward else th.zeros_like(self.g)

    @cached_property
    def w(self) -> th.Tensor:
        return self.solve(self.b)

    def solve_v_and_w(self) -> None:
        """v and w (those not solved yet) in one batched conjugate gradient, g's first as on first use."""
        rhs = {"v": self.g, "w": self.b} if self.has_reward else {"w": self.b}
        missing = [name for name in rhs if name not in self.__dict__]
        if missing:
            solutions = self.solve(th.stack([rhs[name] for name in missing]))
            for name, solution in zip(missing, solutions, strict=True):
                self.__dict__[name] = solution  # where cached_property keeps its value

    @property
    def q(self) -> float:
        return float(self.g @ self.v)

    @property
    def r(self) -> float:
        return float(self.g @ self.w)

    @property
    def s(self) -> float:
        return float(self.b @ self.w)

    @property
    def q_ref(self) -> float:
        """``|g| |v|``, the Cauchy-Schwarz bound of ``q``: its scale, against which round-off is judged."""
        return float(self.g.norm() * self.v.norm())

    @property
    def s_ref(self) -> float:
        """``|b| |w|``, the Cauchy-Schwarz bound of ``s`` (MMD^2 units squared over the Fisher's)."""
        return float(self.b.norm() * self.w.norm())


@dataclass
class StepProposal:
    """A step x (flat, over the actor parameters) and the rule the line search accepts a point with.

    ``accept(reward_gain, cost_change, kl)`` sees the surrogate changes at a trial point; with ``check`` given,
    ``cost_change`` is ``check()`` at that point instead (an estimate of the change of MMD^2 that replaces the
    linearised one, see :meth:`DemoGuidedTRPO._reweighted_mmd2_change`). ``info`` holds diagnostics logged under
    ``train/``. ``direction=None``: no step, theta_k is kept and the line
    search is not run. ``recovery``: the step is the recovery step (logged as ``train/recovery``).
    """

    direction: th.Tensor | None
    accept: Callable[[float, float, float], bool]
    case: str
    info: dict[str, float] = field(default_factory=dict)
    recovery: bool = False
    check: Callable[[], float] | None = None


def window_starts(episode_starts: np.ndarray, window: int) -> np.ndarray:
    """For each (step t, env) of a rollout of shape (n_steps, n_envs), the first step of its window: the later of
    its episode's first step in the rollout (0 for an episode begun before it) and t - window + 1."""
    n_steps = episode_starts.shape[0]
    steps = np.arange(n_steps)[:, None]
    starts = np.where(np.asarray(episode_starts, dtype=bool), steps, 0)
    return np.maximum(np.maximum.accumulate(starts, axis=0), steps - window + 1)


def release_threshold(release_return: float | str | None, demos: Demonstrations | None) -> float | None:
    """The sparse episode return of ``release_return``: a number as it is, ``"demos"`` the mean sparse return that the
    shipped demonstration's manifest records, None none. With ``demos=None`` only the value's type is checked."""
    if release_return is None:
        return None
    if isinstance(release_return, str):
        if release_return != "demos":
            raise ValueError(f"release_return must be a number, 'demos' or None, got {release_return!r}")
        if demos is None:
            return None
        handle = shipped.demo_handle(demos.source) if demos.source is not None else None
        if handle is None:
            raise ValueError(
                "release_return='demos' reads the sparse return from a shipped demonstration's manifest, but these "
                f"demonstrations ({demos.source!r}) are not shipped ones: give their sparse episode return as a number"
            )
        env_id, kind = handle.split("/")
        returns = shipped.manifest(env_id)[kind].get("sparse_returns")
        if not returns:
            raise ValueError(f"the manifest of {handle} records no sparse returns: give release_return as a number")
        return float(np.mean(returns))
    if isinstance(release_return, bool) or not isinstance(release_return, int | float | np.integer | np.floating):
        raise ValueError(f"release_return must be a number, 'demos' or None, got {release_return!r}")
    if not np.isfinite(release_return):
        raise ValueError(f"release_return must be finite, got {release_return}")
    return float(release_return)


def fixed_demo_subset(features: th.Tensor, cap: int = DEMO_REFERENCE_SAMPLES) -> th.Tensor:
    """At most ``cap`` rows of ``features``, all of them in order under the cap, else drawn with a fixed seed: the
    same rows for every model seed, so that a statistic of them depends on the demos alone."""
    if len(features) <= cap:
        return features
    generator = th.Generator().manual_seed(DEMO_REFERENCE_SEED)
    index = th.randperm(len(features), generator=generator)[:cap]
    return features[index.to(features.device)]


def _prefer_fused_adam(optimizer: th.optim.Optimizer) -> None:
    """Run an Adam whose settings leave torch the choice of kernel (``foreach`` and ``fused`` unset) on its fused
    kernel when its parameters are on the CPU, where torch would pick the one-tensor-at-a-time loop (on CUDA it
    picks ``foreach`` itself). The update is Adam's to round-off."""
    if type(optimizer) not in (th.optim.Adam, th.optim.AdamW):
        return
    for group in optimizer.param_groups:
        on_cpu = all(param.device.type == "cpu" and param.is_floating_point() for param in group["params"])
        if on_cpu and group.get("foreach") is None and group.get("fused") is None and not group.get("differentiable"):
            group["fused"] = True


def actor_parameters(policy: nn.Module) -> list[nn.Parameter]:
    """The parameters the trust-region step moves: sb3-contrib TRPO's (the names without "value"), less the critic's
    own features extractor of a policy with ``share_features_extractor=False``, which the critic fit trains."""
    critic_only = set()
    if not getattr(policy, "share_features_extractor", True):
        critic_only = {id(param) for param in policy.vf_features_extractor.parameters()}
    return [param for name, param in policy.named_parameters() if "value" not in name and id(param) not in critic_only]


@document_parameters
class DemoGuidedTRPO(TRPO):
    """
    TRPO guided by demonstrations through the MMD between the agent's state-action pairs and the demos'.

    Shared base of :class:`~sb3_softconstraint.SoftConstraintTRPO` and the demo-guided baselines (paper
    Sec. 3.3 and 5.2); not an algorithm by itself: a subclass says which step to take from the linearised
    problem. The text of its parameters, which the subclasses share, is written once, in
    :data:`~sb3_softconstraint.common.parameter_docs.SHARED_PARAMETERS`; ``@document_parameters`` lists them
    here and in each subclass's docstring. sb3-contrib TRPO's
    ``rollout_buffer_class`` and ``rollout_buffer_kwargs`` are fixed (a
    :class:`~sb3_softconstraint.common.buffers.CostRolloutBuffer` with ``cost_gamma`` and ``cost_gae_lambda``).
    """

    rollout_buffer: CostRolloutBuffer
    #: MultiInputPolicy is not offered: the demos, the features and the cost critic are flat (Box / Discrete)
    policy_aliases: ClassVar[dict[str, type[BasePolicy]]] = {"MlpPolicy": MlpPolicy, "CnnPolicy": CnnPolicy}
    #: whether the algorithm measures MMD^2 and needs the per-step cost, its critic and b
    uses_mmd: ClassVar[bool] = True
    #: whether the algorithm compares (s, a) features of the batch with the demos' (MMD^2, a discriminator)
    uses_features: ClassVar[bool] = True
    #: the actions in the agent's pairs: ``"sampled"`` (the buffer's) or ``"mean"`` (the policy's mean action, so
    #: that the exploration noise the demos do not have is not charged; see :meth:`_pathwise_cost`)
    agent_actions: str = "sampled"
    #: the sparse episode return at which the demonstrations stop binding (SoftConstraintTRPO, MMDPenaltyTRPO), read
    #: by :func:`release_threshold`; None: never
    release_return: float | str | None = None

    def __init__(
        self,
        policy: str | type[ActorCriticPolicy],
        env: GymEnv | str,
        demos: DemoSource | None = None,
        demo_features: DemoFeatures | None = None,
        learning_rate: float | Schedule = 1e-3,
        n_steps: int = 2048,
        batch_size: int = 128,
        gamma: float = 0.99,
        cg_max_steps: int = 15,
        cg_damping: float = 0.1,
        line_search_shrinking_factor: float = 0.8,
        line_search_max_iter: int = 10,
        n_critic_updates: int = 10,
        gae_lambda: float = 0.95,
        use_sde: bool = False,
        sde_sample_freq: int = -1,
        normalize_advantage: bool = True,
        target_kl: float = 0.01,
        sub_sampling_factor: int = 1,
        fvp_sub_sampling: int = 1,
        bandwidth: float | Sequence[float] | str | None = "demos",
        mmd_estimator: str = "unbiased",
        mmd_max_demo_samples: int | None = 5000,
        mmd_max_batch_samples: int | None = None,
        cost_gamma: float = 0.99,
        cost_gae_lambda: float = 0.95,
        cost_truncation_bootstrap: bool = False,
        cost_critic_net_arch: Sequence[int] | None = (64, 64),
        cost_learning_rate: float | None = None,
        center_cost: bool = True,
        stats_window_size: int = 100,
        tensorboard_log: str | None = None,
        policy_kwargs: dict[str, Any] | None = None,
        verbose: int = 0,
        seed: int | None = None,
        device: th.device | str = "auto",
        _init_setup_model: bool = True,
    ):
        if mmd_estimator not in ("unbiased", "biased"):
            raise ValueError(f"mmd_estimator must be 'unbiased' or 'biased', got {mmd_estimator!r}")
        bandwidth = checked_bandwidth(bandwidth)
        _check_cap("mmd_max_demo_samples", mmd_max_demo_samples)
        _check_cap("mmd_max_batch_samples", mmd_max_batch_samples)
        _check_unit_interval("cost_gamma", cost_gamma)
        _check_unit_interval("cost_gae_lambda", cost_gae_lambda)
        if cost_learning_rate is not None and not (isinstance(cost_learning_rate, int | float) and cost_learning_rate > 0):
            raise ValueError(f"cost_learning_rate must be None (use learning_rate) or > 0, got {cost_learning_rate!r}")
        if isinstance(fvp_sub_sampling, bool) or not isinstance(fvp_sub_sampling, int | np.integer) or fvp_sub_sampling < 1:
            raise ValueError(f"fvp_sub_sampling must be an integer >= 1 (1: every pair), got {fvp_sub_sampling!r}")
        if demo_features is not None and not callable(demo_features) and demo_features != VARYING_FEATURES:
            raise ValueError(
                f"demo_features must be None, {VARYING_FEATURES!r} or a callable (obs, acts) -> features, got "
                f"{demo_features!r}"
            )
        super().__init__(
            policy,
            env,
            learning_rate=learning_rate,
            n_steps=n_steps,
            batch_size=batch_size,
            gamma=gamma,
            cg_max_steps=cg_max_steps,
            cg_damping=cg_damping,
            line_search_shrinking_factor=line_search_shrinking_factor,
            line_search_max_iter=line_search_max_iter,
            n_critic_updates=n_critic_updates,
            gae_lambda=gae_lambda,
            use_sde=use_sde,
            sde_sample_freq=sde_sample_freq,
            rollout_buffer_class=CostRolloutBuffer,
            normalize_advantage=normalize_advantage,
            target_kl=target_kl,
            sub_sampling_factor=sub_sampling_factor,
            stats_window_size=stats_window_size,
            tensorboard_log=tensorboard_log,
            policy_kwargs=policy_kwargs,
            verbose=verbose,
            seed=seed,
            device=device,
            _init_setup_model=False,
        )
        self.fvp_sub_sampling = int(fvp_sub_sampling)
        self.demos = demos
        self.demo_features = demo_features
        self.demos_reference: str | None = None
        self.bandwidth = bandwidth
        self.mmd_estimator = mmd_estimator
        self.mmd_max_demo_samples = mmd_max_demo_samples
        self.mmd_max_batch_samples = mmd_max_batch_samples
        self.cost_gamma = cost_gamma
        self.cost_gae_lambda = cost_gae_lambda
        self.cost_truncation_bootstrap = cost_truncation_bootstrap
        self.cost_critic_net_arch = cost_critic_net_arch
        self.cost_learning_rate = cost_learning_rate
        self.center_cost = center_cost
        # Learned state; names differ from constructor arguments so rl-zoo3's ``-i`` cannot reset them.
        self.kernel_bandwidth_: list[float] | None = None
        self._demo_data: Demonstrations | None = None
        if _init_setup_model:
            self._setup_model()
            if demos is not None:
                # Fail at construction, not after the first rollout, when the demos do not fit the env.
                self._resolve_demos()

    # ------------------------------------------------------------------ setup, save, load
    def _setup_model(self) -> None:
        self.rollout_buffer_kwargs = {"cost_gamma": self.cost_gamma, "cost_gae_lambda": self.cost_gae_lambda}
        if self.uses_features:
            self._check_feature_spaces()
        super()._setup_model()
        self._rollout_has_reward = True
        if self.uses_mmd:
            self.cost_critic = self._make_cost_critic().to(self.device)
            lr = self.cost_learning_rate if self.cost_learning_rate is not None else self.lr_schedule(1.0)
            self.cost_critic_optimizer = th.optim.Adam(self.cost_critic.parameters(), lr=lr)
        self._seed_generators(self.seed)

    def _seed_generators(self, seed: int | None) -> None:
        """The generators of the package's own draws (MMD caps, median heuristic, critic minibatches, POfD, BC).

        Seeded from the model's seed; with ``seed=None``, from numpy's global generator (one draw, here),
        so that a run stays reproducible after SB3's ``set_random_seed``. The torch one lives on the
        model's device. Neither reads numpy's or torch's global state afterwards.
        """
        if seed is None:
            seed = int(np.random.randint(2**31 - 1))
        numpy_seed, torch_seed = np.random.SeedSequence(seed).spawn(2)
        self._numpy_rng = np.random.default_rng(numpy_seed)
        self._torch_rng = th.Generator(device=self.device)
        self._torch_rng.manual_seed(int(torch_seed.generate_state(1, np.uint64)[0] >> np.uint64(1)))
        if getattr(self, "rollout_buffer", None) is not None:
            self.rollout_buffer.rng = self._numpy_rng

    def set_random_seed(self, seed: int | None = None) -> None:
        """SB3's seeding (python, numpy, torch, action space, env), and the package's own generators."""
        super().set_random_seed(seed)
        if seed is not None:
            self._seed_generators(seed)

    def _check_feature_spaces(self) -> None:
        """Refuse, at construction, the observation spaces whose raw (s, a) pairs cannot be compared with the demos'."""
        name = type(self).__name__
        if isinstance(self.observation_space, spaces.Dict | spaces.Tuple):
            raise ValueError(
                f"{name} does not support {type(self.observation_space).__name__} observation spaces (MultiInputPolicy): "
                "demonstrations, MMD features and the cost critic are flat. Flatten the observation "
                "(gymnasium.wrappers.FlattenObservation) and record the demos on the flattened env"
            )
        if not callable(self.demo_features) and is_image_space(self.observation_space, check_channels=False):
            raise ValueError(
                f"{name} got image observations {self.observation_space}: raw pixels are meaningless as MMD / "
                "discriminator features. Pass demo_features=f, a callable (obs, acts) -> features of shape (n, d) "
                "(e.g. a frozen encoder or a chosen state subset), applied to the agent's and the demos' pairs alike"
            )

    def _make_cost_critic(self) -> nn.Module:
        net_arch = self.cost_critic_net_arch
        if net_arch is None:
            arch = self.policy.net_arch
            net_arch = arch.get("vf", []) if isinstance(arch, dict) else arch
        input_dim = int(spaces.flatdim(self.observation_space))
        return nn.Sequential(*create_mlp(input_dim, 1, list(net_arch), self.policy.activation_fn))

    def _excluded_save_params(self) -> list[str]:
        # The demo arrays stay out of every checkpoint; ``demos_reference`` keeps where they came from.
        # The generators are seeded again from ``seed`` by ``_setup_model`` on load.
        # The last batch's MMD^2 sample is the update's scratch.
        return [
            *super()._excluded_save_params(),
            "demos",
            "_demo_data",
            "_numpy_rng",
            "_torch_rng",
            "_guidance_sample",
            "_feature_standardiser",
            "_varying_dims_",
            "_release_threshold_",
        ]

    def _get_torch_save_params(self) -> tuple[list[str], list[str]]:
        state_dicts, torch_vars = super()._get_torch_save_params()
        if self.uses_mmd:
            state_dicts = [*state_dicts, "cost_critic", "cost_critic_optimizer"]
        return state_dicts, torch_vars

    def set_demos(self, demos: DemoSource) -> None:
        """Attach (or replace) the demonstrations, e.g. after ``load()``; checked against the spaces now."""
        self.demos = demos
        self._demo_data = None
        self._resolve_demos()

    def save_demos(self, path: str | Path) -> Path:
        """Write the demonstrations to an ``.npz`` archive for :meth:`load_demos`, as SB3's ``save_replay_buffer``
        does for a replay buffer: ``save()`` keeps only where the demos came from (``demos_reference``), which
        in-memory demos (arrays, trajectories) do not have.

        :param path: the file to write; ``.npz`` is appended to a name with another suffix or none
        :return: the path of the written file
        """
        return self._resolve_demos().save(path)

    def load_demos(self, path: str | Path) -> None:
        """Attach the demonstrations :meth:`save_demos` wrote, e.g. after ``load()``, as :meth:`set_demos` does
        (checked against the spaces now); ``demos_reference`` becomes that file.

        :param path: the file :meth:`save_demos` wrote (its ``.npz`` suffix may be left out, as there)
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        if not path.is_file():  # checked here: a missing "Hopper-v5.npz" must not fall back to the shipped handle
            raise FileNotFoundError(f"no demonstrations at '{path}': write them with model.save_demos(path) first")
        self.set_demos(path)

    def _resolve_demos(self) -> Demonstrations:
        if self._demo_data is None:
            source = self.demos
            if source is None and self.demos_reference is not None:
                source = self.demos_reference
            if source is None:
                raise ValueError(
                    f"{type(self).__name__} has no demonstrations: pass demos=... to the constructor, to load(path, "
                    "env=env, demos=...), or call model.set_demos(...) or model.load_demos(path) before learn()"
                )
            demos = Demonstrations.load(source, self.observation_space, self.action_space)
            self._demo_data = demos
            self._varying_dims_ = None
            self._release_threshold_ = release_threshold(self.release_return, demos)
            if demos.source is not None:
                self.demos_reference = demos.source
        return self._demo_data

    # ------------------------------------------------------------------ rollouts
    def collect_rollouts(
        self, env: VecEnv, callback: BaseCallback, rollout_buffer: CostRolloutBuffer, n_rollout_steps: int
    ) -> bool:
        """SB3's ``OnPolicyAlgorithm.collect_rollouts``, step for step, with the callback's hooks called as SB3 calls
        them and the buffer filled with the same values; leaner (no autograd bookkeeping, the Gaussian policy's
        step through :func:`~sb3_softconstraint.common.rollouts.rollout_forward`), and it also notes whether the
        environment paid any reward and, with ``cost_truncation_bootstrap``, where a time limit cut an episode.
        """
        assert self._last_obs is not None, "No previous observation was provided"
        self.policy.set_training_mode(False)
        forward = partial(rollout_forward, self.policy) if has_lean_forward(self.policy) and not self.use_sde else self.policy
        record_truncations = self.uses_mmd and self.cost_truncation_bootstrap

        n_steps = 0
        rollout_buffer.reset()
        self._rollout_has_reward = False
        if self.use_sde:
            self.policy.reset_noise(env.num_envs)

        callback.on_rollout_start()

        while n_steps < n_rollout_steps:
            if self.use_sde and self.sde_sample_freq > 0 and n_steps % self.sde_sample_freq == 0:
                self.policy.reset_noise(env.num_envs)

            obs_tensor = obs_as_tensor(self._last_obs, self.device)  # type: ignore[arg-type]
            with th.inference_mode():
                actions, values, log_probs = forward(obs_tensor)
            # Callbacks see SB3's tensors, made without grad but not inference tensors, which autograd refuses to save.
            values, log_probs = values.clone(), log_probs.clone()
            actions = actions.cpu().numpy()

            clipped_actions = actions
            if isinstance(self.action_space, spaces.Box):
                if self.policy.squash_output:
                    clipped_actions = self.policy.unscale_action(clipped_actions)
                else:
                    clipped_actions = np.clip(actions, self.action_space.low, self.action_space.high)

            new_obs, rewards, dones, infos = env.step(clipped_actions)
            self.num_timesteps += env.num_envs
            # Read now: the time-limit bootstrap below adds gamma V(s_T) to ``rewards`` in place; a step whose
            # only reward is that bootstrap has no reward from the environment.
            self._rollout_has_reward = self._rollout_has_reward or bool(np.any(rewards != 0))

            callback.update_locals(locals())
            if not callback.on_step():
                return False

            self._update_info_buffer(infos, dones)
            n_steps += 1

            if isinstance(self.action_space, spaces.Discrete):
                actions = actions.reshape(-1, 1)

            # SB3's time-limit bootstrap of the reward (its issue #633), and the truncation kept for the cost's.
            for idx, done in enumerate(dones):
                terminal_observation = infos[idx].get("terminal_observation")
                if done and terminal_observation is not None and infos[idx].get("TimeLimit.truncated", False):
                    terminal_obs = self.policy.obs_to_tensor(terminal_observation)[0]
                    with th.no_grad():
                        terminal_value = self.policy.predict_values(terminal_obs)[0]  # type: ignore[arg-type]
                    rewards[idx] += self.gamma * terminal_value
                    if record_truncations:
                        rollout_buffer.record_truncation(n_steps - 1, idx, terminal_observation)

            rollout_buffer.add(
                self._last_obs,  # type: ignore[arg-type]
                actions,
                rewards,
                self._last_episode_starts,  # type: ignore[arg-type]
                values,
                log_probs,
            )
            self._last_obs = new_obs  # type: ignore[assignment]
            self._last_episode_starts = dones

        with th.no_grad():
            values = self.policy.predict_values(obs_as_tensor(new_obs, self.device))  # type: ignore[arg-type]

        rollout_buffer.compute_returns_and_advantage(last_values=values, dones=dones)

        callback.update_locals(locals())

        callback.on_rollout_end()

        return True

    # ------------------------------------------------------------------ features and MMD
    def _features(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """x = [s, a] before standardisation: flat (normalised) observation, action clipped or one-hot; or the
        user's ``demo_features(obs, acts)`` of the observations and the executed (clipped) actions."""
        if self.demo_features == VARYING_FEATURES:
            return self._flat_features(obs, actions)[:, self._varying_dims()]
        if self.demo_features is not None:
            acts = actions
            if isinstance(self.action_space, spaces.Box):
                low = th.as_tensor(self.action_space.low, device=obs.device, dtype=th.float32)
                high = th.as_tensor(self.action_space.high, device=obs.device, dtype=th.float32)
                acts = th.clamp(actions.float(), low, high)
            features = self.demo_features(obs.float(), acts)
            if not isinstance(features, th.Tensor) or features.ndim != 2 or len(features) != len(obs):
                shape = tuple(features.shape) if isinstance(features, th.Tensor) else type(features).__name__
                raise ValueError(f"demo_features must return a tensor of shape ({len(obs)}, d), got {shape}")
            return features.float()
        return self._flat_features(obs, actions)

    def _flat_features(self, obs: th.Tensor, actions: th.Tensor) -> th.Tensor:
        """[flat s, clipped or one-hot a]."""
        obs_features = preprocess_obs(obs, self.observation_space, normalize_images=False).reshape(len(obs), -1).float()
        if isinstance(self.action_space, spaces.Box):
            # The buffer keeps the unclipped Gaussian samples; the env only ever saw them clipped.
            low = th.as_tensor(self.action_space.low, device=obs.device, dtype=th.float32)
            high = th.as_tensor(self.action_space.high, device=obs.device, dtype=th.float32)
            act_features = th.clamp(actions.reshape(len(actions), -1).float(), low.flatten(), high.flatten())
        elif isinstance(self.action_space, spaces.Discrete):
            act_features = F.one_hot(actions.long().flatten(), int(self.action_space.n)).float()
        else:
            raise NotImplementedError(f"{type(self).__name__} supports Box and Discrete actions, not {self.action_space}")
        return th.cat([obs_features, act_features], dim=1)

    def _varying_dims(self) -> th.Tensor:
        """The dimensions of [s, a] that are not constant over the demonstrations (a constant one would enter every
        kernel with the z-score of the agent's departure from it over a floored std)."""
        if getattr(self, "_varying_dims_", None) is None:
            demos = self._resolve_demos()
            flat = self._flat_features(
                th.tensor(np.asarray(demos.obs), device=self.device), th.tensor(np.asarray(demos.acts), device=self.device)
            )
            varying = (flat != flat[:1]).any(dim=0)
            if not bool(varying.any()):
                raise ValueError("demo_features='varying': every feature is constant in the demonstrations")
            self._varying_dims_ = th.nonzero(varying).flatten()
        return self._varying_dims_

    def _feature_width(self) -> int:
        """The number of features of a pair (needs the demonstrations unless the features are the default x = [s, a])."""
        if self.demo_features is None:
            return int(spaces.flatdim(self.observation_space) + spaces.flatdim(self.action_space))
        return int(self._demo_features(self._resolve_demos()).shape[1])

    def _released(self) -> bool | None:
        """Whether the mean sparse return of a full window of training episodes (SB3's ``ep_info_buffer``, the last
        ``stats_window_size``) has reached ``release_return``; None where no release is set. Logged as
        ``train/released``."""
        self._resolve_demos()
        threshold = self._release_threshold_
        if threshold is None:
            return None
        episodes = self.ep_info_buffer if self.ep_info_buffer is not None else []
        sparse = [info["sparse_r"] for info in episodes if "sparse_r" in info]
        if episodes and not sparse and not getattr(self, "_warned_no_sparse_return", False):
            self._warned_no_sparse_return = True
            warnings.warn(
                f"{type(self).__name__}: release_return is set but no training episode has a sparse return "
                "(info['episode']['sparse_r']): wrap the env in sb3_softconstraint.envs.SparseReward, or the "
                "demonstrations never stop binding",
                stacklevel=2,
            )
        released = bool(len(sparse) >= episodes.maxlen and np.mean(sparse) >= threshold) if sparse else False
        self.logger.record("train/released", float(released))
        return released

    def _demo_features(self, demos: Demonstrations) -> th.Tensor:
        """Demo features through the live VecNormalize statistics (read, never updated)."""
        obs = demos.obs
        vec_normalize = self.get_vec_normalize_env()
        if vec_normalize is not None and vec_normalize.norm_obs:
            obs = vec_normalize.normalize_obs(obs)
        obs_t = th.tensor(np.asarray(obs), device=self.device)
        acts_t = th.tensor(np.asarray(demos.acts), device=self.device)
        return self._features(obs_t, acts_t)

    @staticmethod
    def _standardiser(demo_features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        mean = demo_features.mean(dim=0)
        std = demo_features.std(dim=0) if len(demo_features) > 1 else th.ones_like(mean)
        # A feature the demos barely vary (one trajectory) would otherwise dominate every distance.
        floor = th.clamp(std.median() * 0.1, min=1e-6)
        return mean, th.clamp(std, min=float(floor))

    def _subsample_index(self, n: int, cap: int | None) -> th.Tensor | None:
        """The rows of a ``cap``-row subsample of ``n`` rows, drawn uniformly without replacement; None (all of them,
        in order) under the cap."""
        if cap is None or n <= cap:
            return None
        return th.randperm(n, generator=self._torch_rng, device=self._torch_rng.device)[:cap].to(self.device)

    def _subsample(self, features: th.Tensor, cap: int | None) -> th.Tensor:
        """``cap`` rows drawn uniformly without replacement (all of them, in order, under the cap)."""
        index = self._subsample_index(len(features), cap)
        return features if index is None else features[index]

    def _standardised_features(self) -> tuple[th.Tensor, th.Tensor]:
        """(agent features of the buffer in time-major order, demo features), standardised by the demos."""
        buffer = self.rollout_buffer
        demo_x = self._demo_features(self._resolve_demos())
        obs = obs_as_tensor(buffer.flat_view("observations"), self.device)
        if self.agent_actions == "mean":
            with th.no_grad():
                actions = self.policy.get_distribution(obs).mode()
        else:
            actions = th.as_tensor(buffer.flat_view("actions"), device=self.device)
        agent_x = self._features(obs, actions)
        mean, std = self._standardiser(demo_x)
        self._feature_standardiser = (mean, std)
        return (agent_x - mean) / std, (demo_x - mean) / std

    def _pathwise_cost(self, obs: th.Tensor) -> th.Tensor:
        """With ``agent_actions="mean"``: mean_t 2 f(s_t, mu_theta(s_t)), f this batch's witness held fixed. Its
        gradient is the part of the gradient of MMD^2 that moves through the mean action itself; the likelihood-ratio
        term of the cost advantages carries the part through the states the policy visits."""
        agent_sub, demo_sub = self._guidance_sample[:2]
        mean, std = self._feature_standardiser
        points = (self._features(obs, self.policy.get_distribution(obs).mode()) - mean) / std
        return 2.0 * witness(points, agent_sub, demo_sub, self.kernel_bandwidth_).double().mean()

    def _compute_guidance(self) -> float:
        """Measure MMD^2 of the batch against the demos and write the per-step cost 2 f(x_t) into the buffer."""
        buffer = self.rollout_buffer
        agent_x, demo_x = self._standardised_features()
        demo_sub = self._subsample(demo_x, self.mmd_max_demo_samples)
        agent_index = self._subsample_index(len(agent_x), self.mmd_max_batch_samples)
        agent_sub = agent_x if agent_index is None else agent_x[agent_index]
        # What the reweighted MMD^2 of a line-search candidate needs, in the buffer's time-major order (get() later
        # reorders the buffer).
        self._guidance_sample = (agent_sub, demo_sub, agent_index, buffer.observations, buffer.actions, buffer.episode_starts)
        if self.kernel_bandwidth_ is None:
            if self.bandwidth is None:
                self.kernel_bandwidth_ = [median_bandwidth(agent_sub, demo_sub, generator=self._torch_rng)]
            elif self.bandwidth == "demos":
                # The demos alone (a fixed set, a fixed subset of it if large): the same sigma for every seed.
                self.kernel_bandwidth_ = [median_bandwidth(fixed_demo_subset(demo_x))]
            elif isinstance(self.bandwidth, int | float):
                self.kernel_bandwidth_ = [float(self.bandwidth)]
            else:
                self.kernel_bandwidth_ = [float(sigma) for sigma in self.bandwidth]
        with th.no_grad():
            mmd2_now = float(mmd2(agent_sub, demo_sub, self.kernel_bandwidth_, unbiased=self.mmd_estimator == "unbiased"))
            costs = 2.0 * witness(agent_x, agent_sub, demo_sub, self.kernel_bandwidth_)
        self.logger.record("train/mean_cost", float(costs.mean()))
        if self.center_cost:
            costs = costs - costs.mean()
        buffer.set_costs(costs.cpu().numpy())
        self.logger.record("train/mmd2", mmd2_now)
        self.logger.record("train/kernel_bandwidth", float(np.mean(self.kernel_bandwidth_)))
        return mmd2_now

    # ------------------------------------------------------------------ critics
    def _cost_values(self, obs: np.ndarray) -> np.ndarray:
        with th.no_grad():
            obs_t = preprocess_obs(obs_as_tensor(obs, self.device), self.observation_space, normalize_images=False)
            return self.cost_critic(obs_t.reshape(len(obs_t), -1).float()).flatten().cpu().numpy()

    def _truncation_cost_values(self) -> np.ndarray | None:
        """V_c of the terminal observations of the episodes a time limit cut, for the cost bootstrap (None: off)."""
        buffer = self.rollout_buffer
        if not self.cost_truncation_bootstrap or not buffer.terminal_observations:
            return None
        return self._cost_values(np.stack(buffer.terminal_observations))

    def _fit_critics(self) -> None:
        """Fit the value critic (as TRPO) and the cost critic on this batch's Monte-Carlo cost-to-go.

        The cost is new every update (the witness depends on the batch), so the cost critic is refit
        before it serves as the baseline of this batch's cost advantages. Both fits share one pass
        over the minibatches.
        """
        buffer = self.rollout_buffer
        obs_np = buffer.flat_view("observations")
        if self.uses_mmd:
            buffer.compute_cost_returns(
                self._cost_values(obs_np),
                self._cost_values(self._last_obs),
                self._last_episode_starts,
                self._truncation_cost_values(),
            )
        obs = obs_as_tensor(obs_np, self.device)
        returns = th.as_tensor(buffer.flat_view("returns"), device=self.device)
        cost_returns = th.as_tensor(buffer.flat_view("cost_returns"), device=self.device)
        actor_params = actor_parameters(self.policy)
        optimizers = [self.policy.optimizer, *([self.cost_critic_optimizer] if self.uses_mmd else [])]
        for optimizer in optimizers:
            _prefer_fused_adam(optimizer)
        # The whole minibatch schedule at once: the same draws from the model's generator, in the same order.
        rng = self._torch_rng
        permutations = [th.randperm(len(obs), generator=rng, device=rng.device) for _ in range(self.n_critic_updates)]
        tensors = [obs, returns]
        if self.uses_mmd:
            # The cost critic's input, as _cost_values gives it; indexing commutes with the preprocessing.
            cost_inputs = preprocess_obs(obs, self.observation_space, normalize_images=False).reshape(len(obs), -1).float()
            tensors += [cost_inputs, cost_returns]
        value_losses, cost_losses = [], []
        for permutation in permutations:
            permutation = permutation.to(self.device)
            # One gather per epoch; the minibatches are views of it.
            for batch in zip(*(tensor[permutation].split(self.batch_size) for tensor in tensors), strict=True):
                value_loss = F.mse_loss(self.policy.predict_values(batch[0]).flatten(), batch[1])
                loss = value_loss
                if self.uses_mmd:
                    # The two critics share no parameter: one backward of the sum gives each its own gradient.
                    cost_loss = F.mse_loss(self.cost_critic(batch[2]).flatten(), batch[3])
                    loss = value_loss + cost_loss
                    cost_losses.append(cost_loss.detach())
                value_losses.append(value_loss.detach())
                for optimizer in optimizers:
                    optimizer.zero_grad()
                loss.backward()
                # Actor parameters (and anything shared with them) move only through the trust-region step.
                for param in actor_params:
                    param.grad = None
                for optimizer in optimizers:
                    optimizer.step()
        self.logger.record("train/value_loss", float(th.stack(value_losses).mean()))
        if self.uses_mmd:
            # The refit critic bootstraps the advantages, as it is their baseline.
            buffer.compute_cost_advantages(
                self._cost_values(obs_np),
                self._cost_values(self._last_obs),
                self._last_episode_starts,
                self._truncation_cost_values(),
            )
            self.logger.record("train/cost_value_loss", float(th.stack(cost_losses).mean()))
            self.logger.record(
                "train/cost_explained_variance",
                float(explained_variance(buffer.cost_values.flatten(), buffer.cost_returns.flatten())),
            )

    # ------------------------------------------------------------------ linearisation and line search
    def _linearise(self) -> LinearisedProblem:
        """g and b at theta_k, with the Fisher products and the batched CG that give v = H^-1 g and w = H^-1 b."""
        data = next(self.rollout_buffer.get(batch_size=None))
        if self.sub_sampling_factor > 1:
            data = type(data)(*(tensor[:: self.sub_sampling_factor] for tensor in data))
        actions = data.actions
        if isinstance(self.action_space, spaces.Discrete):
            actions = actions.long().flatten()
        with th.no_grad():
            old_distribution = copy.copy(self.policy.get_distribution(data.observations))

        has_reward = self._rollout_has_reward
        advantages = data.advantages
        if not has_reward:
            # A batch without any reward has no information about the return: normalising its
            # advantages would turn value-function noise into a unit-size gradient.
            advantages = th.zeros_like(advantages)
        elif self.normalize_advantage:
            advantages = (advantages - advantages.mean()) / (advantages.std() + 1e-8)
        # Centred, not rescaled: b keeps the units of MMD^2 so that b.x predicts its change.
        cost_advantages = data.cost_advantages - data.cost_advantages.mean()

        pathwise = self.uses_mmd and self.agent_actions == "mean"

        def surrogates() -> tuple[th.Tensor, th.Tensor, th.Tensor]:
            distribution = self.policy.get_distribution(data.observations)
            ratio = th.exp(distribution.log_prob(actions) - data.old_log_prob)
            kl = kl_divergence(distribution, old_distribution).mean()
            cost = (cost_advantages * ratio).mean()
            if pathwise:
                cost = cost + self._pathwise_cost(data.observations).to(cost.dtype)
            return (advantages * ratio).mean(), cost, kl

        reward_objective, cost_objective, kl_div = surrogates()
        self.policy.optimizer.zero_grad()
        fisher_products = self._fisher_products(data.observations, old_distribution, kl_div)
        actor_params = fisher_products.params
        g = flat_grad(reward_objective, actor_params, retain_graph=True)
        b = flat_grad(cost_objective, actor_params, retain_graph=True) if self.uses_mmd else th.zeros_like(g)
        reward_0, cost_0 = reward_objective.item(), cost_objective.item()

        def solve(rhs: th.Tensor) -> th.Tensor:
            """H^-1 of each row of ``rhs`` (k, n), or of one vector, in one batched conjugate gradient."""
            block = rhs.reshape(-1, rhs.shape[-1])
            # sb3-contrib's start, 1e-4 N(0, 1) from torch's generator, one draw per right-hand side in order: a
            # truncated CG keeps part of its start, and so the steps stay those of separate solves.
            start = th.stack([CG_START_SCALE * th.randn_like(row) for row in block])
            solution = batched_conjugate_gradient(
                fisher_products, block, start, self.cg_max_steps, early_exit=self.device.type == "cpu"
            )
            return solution.reshape(rhs.shape).detach()

        def evaluate() -> tuple[float, float, float]:
            with th.no_grad():
                reward, cost, kl = surrogates()
            return float(reward) - reward_0, float(cost) - cost_0, float(kl)

        def fisher_product(vector: th.Tensor) -> th.Tensor:
            return fisher_products(vector[None])[0].detach()

        return LinearisedProblem(actor_params, g.detach(), b.detach(), solve, fisher_product, evaluate, has_reward)

    def _fisher_products(self, obs: th.Tensor, old_distribution: Distribution, kl: th.Tensor) -> MlpFisher | AutogradFisher:
        """The damped Fisher products at theta_k, on every ``fvp_sub_sampling``-th pair of ``obs``, for a block of
        vectors at once: the Gauss-Newton form for SB3's MLP actors, sb3-contrib's product for the others.

        ``kl`` is the mean KL on ``obs`` (with its graph), for sb3-contrib's product.
        """
        if self.fvp_sub_sampling > 1:
            obs = obs[:: self.fvp_sub_sampling]
            with th.no_grad():
                old_distribution = copy.copy(self.policy.get_distribution(obs))
            kl = kl_divergence(self.policy.get_distribution(obs), old_distribution).mean()
        actor_params = actor_parameters(self.policy)
        if MlpFisher.supports(self.policy, actor_params):
            return MlpFisher(self.policy, actor_params, obs, old_distribution, self.cg_damping)
        return AutogradFisher(self.hessian_vector_product, list(self.policy.named_parameters()), kl)

    def _line_search(self, problem: LinearisedProblem, proposal: StepProposal) -> tuple[bool, int, float]:
        """Backtrack along the step by ``line_search_shrinking_factor`` until ``proposal.accept`` holds.

        Returns (accepted, number of shrinks, KL at the accepted point). No point accepted: theta_k is kept.
        """
        params = problem.actor_params
        original = [param.detach().clone() for param in params]
        coefficient = 1.0
        with th.no_grad():
            for shrinks in range(self.line_search_max_iter):
                start = 0
                for param, original_param in zip(params, original, strict=True):
                    n = param.numel()
                    param.copy_(original_param + coefficient * proposal.direction[start : start + n].view_as(param))
                    start += n
                reward_gain, cost_change, kl = problem.evaluate()
                checked = cost_change
                if proposal.check is not None and np.isfinite(kl) and (kl <= self.target_kl or shrinks == 0):
                    checked = proposal.check()
                    if shrinks == 0:  # what the check said of the full step, accepted or not
                        self.logger.record("train/reweighted_mmd2_change_full_step", checked)
                if np.isfinite(kl) and proposal.accept(reward_gain, checked, kl):
                    self.logger.record("train/reward_surrogate_gain", reward_gain)
                    self.logger.record("train/predicted_mmd2_change", cost_change)
                    if proposal.check is not None:
                        self.logger.record("train/reweighted_mmd2_change", checked)
                    return True, shrinks, kl
                coefficient *= self.line_search_shrinking_factor
            for param, original_param in zip(params, original, strict=True):
                param.copy_(original_param)
        return False, self.line_search_max_iter, 0.0

    def _reweighted_mmd2_change(self) -> Callable[[], float]:
        """A function giving, at the current actor parameters theta, the change of this batch's MMD^2 against the
        demos when each pair (s_t, a_t) is reweighted by the product of pi_theta(a | s) / pi_k(a | s) over the steps
        of its episode up to t, at most 1 / (1 - cost_gamma) of them (:class:`~sb3_softconstraint.common.mmd.
        ReweightedMMD2`): an estimate of a candidate's MMD^2 from the current batch, without new rollouts. Unlike
        b.x it keeps the second-order term of MMD^2 in the agent's distribution. With ``agent_actions="mean"`` the
        pairs hold the candidate's mean actions and the product stops before step t. Call after
        :meth:`_compute_guidance`.
        """
        agent_sub, demo_sub, index, obs, actions, episode_starts = self._guidance_sample
        n_steps, n_envs = episode_starts.shape
        obs = obs_as_tensor(obs.reshape(n_steps * n_envs, *obs.shape[2:]), self.device)
        actions = th.as_tensor(actions.reshape(n_steps * n_envs, *actions.shape[2:]), device=self.device)
        if isinstance(self.action_space, spaces.Discrete):
            actions = actions.long().flatten()
        window = max(1, round(1.0 / (1.0 - self.cost_gamma))) if self.cost_gamma < 1 else n_steps
        first = th.as_tensor(window_starts(episode_starts, window) * n_envs + np.arange(n_envs), device=self.device)
        first = first.flatten()
        reweighted = ReweightedMMD2(agent_sub, demo_sub, self.kernel_bandwidth_, unbiased=self.mmd_estimator == "unbiased")

        def log_prob() -> th.Tensor:
            with th.no_grad():
                return self.policy.get_distribution(obs).log_prob(actions).double()

        log_prob_k = log_prob()
        mmd2_k = reweighted(th.ones(len(agent_sub), dtype=th.float64, device=self.device))
        mean_actions = self.agent_actions == "mean"
        if mean_actions:
            pair_obs = obs if index is None else obs[index]
            standard_mean, standard_std = self._feature_standardiser

        def change() -> float:
            # a window's sum as a difference of cumulative sums over the time-major rows (t * n_envs + env)
            log_ratio = (log_prob() - log_prob_k).reshape(n_steps, n_envs)
            cumulative = th.cat([th.zeros(1, n_envs, dtype=th.float64, device=self.device), log_ratio.cumsum(0)]).flatten()
            log_weight = cumulative[n_envs:] - cumulative[first]
            if mean_actions:  # the pair's action is the mean: only the steps before t move its distribution
                log_weight = log_weight - log_ratio.flatten()
            if index is not None:
                log_weight = log_weight[index]
            # self-normalised weights: a common factor cancels, and subtracting the max keeps exp finite
            weights = th.exp(log_weight - log_weight.max())
            if not bool(th.isfinite(weights).all()):
                return float("inf")
            if not mean_actions:
                return reweighted(weights) - mmd2_k
            with th.no_grad():
                points = self._features(pair_obs, self.policy.get_distribution(pair_obs).mode())
            candidate = ReweightedMMD2((points - standard_mean) / standard_std, demo_sub, self.kernel_bandwidth_,
                                       unbiased=self.mmd_estimator == "unbiased")  # fmt: skip
            return candidate(weights) - mmd2_k

        return change

    # ------------------------------------------------------------------ the update
    def _choose_step(self, problem: LinearisedProblem, mmd2_now: float) -> StepProposal:
        """The algorithm-specific part: which step to take from the linearised problem."""
        raise NotImplementedError

    def _after_update(self) -> None:
        """Hook run once per update after the policy step (e.g. tolerance or penalty annealing)."""

    def _recovery_proposal(self, problem: LinearisedProblem, case: str = "recovery") -> StepProposal:
        """Natural-gradient descent on MMD^2 to the edge of the trust region, x = -sqrt(2 delta / s) w (paper eq.
        recovery); accepted where the KL holds and the predicted MMD^2 decreases."""
        s, delta = problem.s, self.target_kl
        # s against its own scale |b| |w| (b carries MMD^2 units, which vary by orders of magnitude between tasks).
        beta = -float(np.sqrt(2 * delta / s)) if s > ROUNDOFF_RTOL * problem.s_ref else 0.0

        # KL <= delta and a predicted MMD^2 decrease; the reward is not looked at (line_search_accepts).
        decreases_mmd = partial(line_search_accepts, "recovery", c=0.0, delta=delta)
        return StepProposal(beta * problem.w, decreases_mmd, case, {"s": s}, recovery=True)

    def _trpo_proposal(
        self, problem: LinearisedProblem, gradient: th.Tensor, gain: Callable[[float, float], float], case: str = "trpo"
    ) -> StepProposal:
        """TRPO's step along H^-1 ``gradient``, sized to the KL radius; accepted where ``gain(reward, cost)`` > 0."""
        direction = problem.v if gradient is problem.g else problem.solve(gradient)
        # x'Hx of the CG solution, as TRPO sizes its step (not g.v, which CG's truncation makes differ).
        fisher_direction = problem.fisher_product(direction)
        curvature = float(direction @ fisher_direction)
        delta = self.target_kl
        # Scale-free: x'Hx against its Cauchy-Schwarz bound |x| |Hx| (the direction may be in any units).
        scale = float(direction.norm() * fisher_direction.norm())
        step = np.sqrt(2 * delta / curvature) if curvature > ROUNDOFF_RTOL * scale else 0.0

        def improves(reward_gain: float, cost_change: float, kl: float) -> bool:
            return kl <= delta and gain(reward_gain, cost_change) > 0

        return StepProposal(step * direction, improves, case)

    def train(self) -> None:
        self.policy.set_training_mode(True)
        # The cost critic follows the learning-rate schedule unless it has a rate of its own.
        own_rate = self.cost_learning_rate is not None or not self.uses_mmd
        self._update_learning_rate([self.policy.optimizer] + ([] if own_rate else [self.cost_critic_optimizer]))

        mmd2_now = self._compute_guidance() if self.uses_mmd else float("nan")
        self._fit_critics()
        problem = self._linearise()
        proposal = self._choose_step(problem, mmd2_now)
        searched = proposal.direction is not None
        accepted, shrinks, kl = self._line_search(problem, proposal) if searched else (False, 0, 0.0)
        self._after_update()
        self._n_updates += 1

        buffer = self.rollout_buffer
        self.logger.record("train/step_case", proposal.case, exclude="tensorboard")
        self.logger.record("train/recovery", float(proposal.recovery))
        self.logger.record("train/batch_has_reward", float(problem.has_reward))
        for key, value in proposal.info.items():
            self.logger.record(f"train/{key}", value)
        if searched:
            self.logger.record("train/is_line_search_success", float(accepted))
            self.logger.record("train/line_search_shrinks", shrinks)
        self.logger.record("train/kl_divergence_loss", kl)
        self.logger.record("train/explained_variance", explained_variance(buffer.values.flatten(), buffer.returns.flatten()))
        if hasattr(self.policy, "log_std"):
            self.logger.record("train/std", th.exp(self.policy.log_std).mean().item())
        self.logger.record("train/n_updates", self._n_updates, exclude="tensorboard")
