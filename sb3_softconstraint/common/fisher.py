"""Fisher-vector products on several vectors at once and the conjugate-gradient solve that uses them.

TRPO's Fisher product (sb3-contrib's ``hessian_vector_product``) differentiates the KL gradient a second time,
one vector per backward pass. At theta_k the KL's gradient with respect to the distribution's parameters (the
policy's outputs) is exactly zero, so its Hessian is the Gauss-Newton product H = J' A J (J the Jacobian of the
outputs, A the Hessian of the KL in the outputs) and the terms of the double backward that multiply that zero
gradient are not needed. :class:`MlpFisher` computes J' A J V for a block of vectors V through SB3's MLP policies:
a forward-mode pass for J V, A by autograd on the (small) outputs, a reverse pass for J' (A J V), with the
network's activations of theta_k kept from one forward pass. :func:`batched_conjugate_gradient` solves for several
right-hand sides in lockstep, sharing each block product.
"""

from collections.abc import Callable, Sequence

import torch as th
from stable_baselines3.common.distributions import (
    CategoricalDistribution,
    DiagGaussianDistribution,
    Distribution,
    kl_divergence,
)
from stable_baselines3.common.policies import ActorCriticPolicy
from torch import nn

#: the scale of the start of sb3-contrib's ``conjugate_gradient_solver``, ``1e-4 * th.randn_like(b)``
CG_START_SCALE = 1e-4
#: activations applied element by element (their derivative is a diagonal matrix)
ELEMENTWISE_ACTIVATIONS = (nn.Tanh, nn.ReLU, nn.LeakyReLU, nn.ELU, nn.SELU, nn.SiLU, nn.GELU, nn.Sigmoid, nn.Softplus)


def batched_conjugate_gradient(
    fisher_products: Callable[[th.Tensor], th.Tensor],
    rhs: th.Tensor,
    x0: th.Tensor,
    max_iter: int,
    residual_tol: float = 1e-10,
    early_exit: bool = True,
) -> th.Tensor:
    """Solve H x_i = rhs_i for each row of ``rhs`` (k, n) by conjugate gradient, all rows in lockstep.

    Each row follows sb3-contrib's ``conjugate_gradient_solver`` (start ``x0``, at most ``max_iter`` products,
    stop once the squared residual is below ``residual_tol``): the rows are independent CG runs that share each
    call ``fisher_products(P)`` on the (k, n) block of search directions. A row whose residual fell below the
    tolerance is frozen (its step length is zero), so it stops as the reference does without the others stopping.
    ``early_exit`` ends the loop once every row is frozen: that reads a tensor on the host, so it is for the CPU;
    without it the loop runs ``max_iter`` products and nothing in it waits for the device.
    """
    x = x0.clone()
    residual = rhs - fisher_products(x)
    residual_norm = (residual * residual).sum(dim=1)
    active = residual_norm >= residual_tol
    p = residual.clone()
    for i in range(max_iter):
        if early_exit and not bool(active.any()):
            break
        fisher_p = fisher_products(p)
        # th.where: a frozen row's 0 / 0 never reaches x.
        alpha = th.where(active, residual_norm / (p * fisher_p).sum(dim=1), th.zeros_like(residual_norm))
        x += alpha[:, None] * p
        if i == max_iter - 1:
            break
        residual -= alpha[:, None] * fisher_p
        new_residual_norm = (residual * residual).sum(dim=1)
        active = active & (new_residual_norm >= residual_tol)
        beta = th.where(active, new_residual_norm / residual_norm, th.zeros_like(residual_norm))
        residual_norm = th.where(active, new_residual_norm, residual_norm)
        p = residual + beta[:, None] * p
    return x


class MlpFisher:
    """The damped Fisher products H V + damping V at theta_k of an SB3 MLP actor, for a block V (k, n) at once.

    Equal to sb3-contrib's ``hessian_vector_product`` on each row (tests/test_fast_update.py), for the actor of an
    :class:`ActorCriticPolicy` whose actor's features extractor (shared or not) has no parameters, whose
    ``mlp_extractor.policy_net`` is Linear layers and element-wise activations and whose ``action_net`` is Linear,
    with a diagonal Gaussian (no gSDE) or a categorical distribution; :meth:`supports` says whether a policy is one.
    ``params`` are the actor's parameters in the order of the flat vectors; ``obs`` the observations the KL is
    averaged over and ``old_distribution`` the distribution at theta_k on them.
    """

    def __init__(
        self,
        policy: ActorCriticPolicy,
        params: Sequence[nn.Parameter],
        obs: th.Tensor,
        old_distribution: Distribution,
        damping: float,
    ):
        self.damping = damping
        self.params = list(params)
        by_id = {id(param): name for name, param in policy.named_parameters()}
        self.names = [by_id[id(param)] for param in params]
        self.shapes = [param.shape for param in params]
        self.sizes = [param.numel() for param in params]
        self.gaussian = isinstance(policy.action_dist, DiagGaussianDistribution)
        # theta_k's activations: the input of every Linear layer and the derivative of every activation.
        self.layers: list[tuple[str, nn.Linear, th.Tensor]] = []
        self.derivatives: list[th.Tensor | None] = []
        with th.no_grad():
            # The actor's features as ActorCriticPolicy.get_distribution takes them (its own extract_features returns
            # the actor's and the critic's pair when share_features_extractor=False).
            hidden = super(ActorCriticPolicy, policy).extract_features(obs, policy.pi_features_extractor)
            modules = [
                (f"mlp_extractor.policy_net.{name}", module)
                for name, module in policy.mlp_extractor.policy_net.named_children()
            ]
            for name, module in [*modules, ("action_net", policy.action_net)]:
                if isinstance(module, nn.Linear):
                    self.layers.append((name, module, hidden))
                    self.derivatives.append(None)
                    hidden = module(hidden)
                else:
                    with th.enable_grad():
                        pre = hidden.detach().requires_grad_(True)
                        (derivative,) = th.autograd.grad(module(pre).sum(), pre)
                    self.derivatives[-1] = derivative
                    hidden = module(hidden)
        # A, the Hessian of the mean KL in the outputs (mean actions and log_std, or logits), by autograd on them.
        self.outputs = [hidden.detach().requires_grad_(True)]
        if self.gaussian:
            self.outputs.append(policy.log_std.detach().requires_grad_(True))
        distribution = type(policy.action_dist).__new__(type(policy.action_dist))
        distribution.__dict__.update(policy.action_dist.__dict__)
        with th.enable_grad():
            kl = kl_divergence(distribution.proba_distribution(*self.outputs), old_distribution).mean()
            self.kl_gradient = th.autograd.grad(kl, self.outputs, create_graph=True)

    @staticmethod
    def supports(policy: nn.Module, params: Sequence[nn.Parameter]) -> bool:
        if not isinstance(policy, ActorCriticPolicy) or policy.use_sde:
            return False
        if not isinstance(policy.action_dist, DiagGaussianDistribution | CategoricalDistribution):
            return False
        if not isinstance(policy.action_net, nn.Linear) or any(True for _ in policy.pi_features_extractor.parameters()):
            return False
        layers = list(policy.mlp_extractor.policy_net.children())
        if not all(isinstance(layer, (nn.Linear, *ELEMENTWISE_ACTIVATIONS)) for layer in layers):
            return False
        # Each activation follows a Linear layer (its derivative is taken at that layer's output).
        if any(
            isinstance(layer, ELEMENTWISE_ACTIVATIONS) and (i == 0 or not isinstance(layers[i - 1], nn.Linear))
            for i, layer in enumerate(layers)
        ):
            return False
        expected = {id(param) for param in policy.mlp_extractor.policy_net.parameters()}
        expected |= {id(param) for param in policy.action_net.parameters()}
        if isinstance(policy.action_dist, DiagGaussianDistribution):
            expected.add(id(policy.log_std))
        return {id(param) for param in params} == expected and len(params) == len(expected)

    def __call__(self, vectors: th.Tensor) -> th.Tensor:
        """H V + damping V for the rows of ``vectors`` (k, n).

        The tangents and cotangents are laid out (N, k, width), so that each layer costs one matrix product per
        direction for all k vectors, with no copies.
        """
        k = len(vectors)
        pieces = th.split(vectors, self.sizes, dim=1)
        tangents = {name: piece.reshape(k, *shape) for name, piece, shape in zip(self.names, pieces, self.shapes, strict=True)}
        # J V: forward mode through the layers (the features do not depend on the parameters).
        tangent = None
        for (name, layer, inputs), derivative in zip(self.layers, self.derivatives, strict=True):
            n, width = len(inputs), layer.out_features
            # inputs (N, in) times the k weight tangents side by side: (N, k * out), read as (N, k, out).
            out = (inputs @ tangents[f"{name}.weight"].reshape(k * width, -1).T).view(n * k, width)
            if tangent is not None:
                out = th.addmm(out, tangent.reshape(n * k, -1), layer.weight.detach().T)
            out = out.view(n, k, width)
            if layer.bias is not None:
                out = out + tangents[f"{name}.bias"]
            tangent = out if derivative is None else out * derivative[:, None, :]
        output_tangents = [tangent] + ([tangents["log_std"]] if self.gaussian else [])
        # A (J V), one vector at a time on the small graph of the outputs.
        rows = [
            th.autograd.grad(
                self.kl_gradient,
                self.outputs,
                grad_outputs=[output_tangents[0][:, i], *(t[i] for t in output_tangents[1:])],
                retain_graph=True,
            )
            for i in range(k)
        ]
        cotangent = th.stack([row[0] for row in rows], dim=1)
        grads: dict[str, th.Tensor] = {}
        if self.gaussian:
            grads["log_std"] = th.stack([row[1] for row in rows])
        # J' (A J V): reverse mode through the same layers.
        for index in range(len(self.layers) - 1, -1, -1):
            name, layer, inputs = self.layers[index]
            n, width = len(inputs), layer.out_features
            derivative = self.derivatives[index]
            if derivative is not None:
                cotangent = cotangent * derivative[:, None, :]
            grads[f"{name}.weight"] = (cotangent.reshape(n, k * width).T @ inputs).view(k, width, -1)
            if layer.bias is not None:
                grads[f"{name}.bias"] = cotangent.sum(dim=0)
            if index > 0:
                cotangent = (cotangent.reshape(n * k, width) @ layer.weight.detach()).view(n, k, -1)
        flat = th.cat([grads[name].reshape(k, -1) for name in self.names], dim=1)
        return flat + self.damping * vectors


class AutogradFisher:
    """sb3-contrib's damped Fisher product (the KL gradient differentiated again), one row of V at a time.

    For the actors :class:`MlpFisher` does not cover (gSDE, a features extractor with parameters, custom
    networks). ``params`` are the actor's parameters the KL depends on, in ``named_parameters`` order, skipping
    the names with "value" as sb3-contrib does.
    """

    def __init__(
        self,
        hessian_vector_product: Callable[[list[nn.Parameter], th.Tensor, th.Tensor], th.Tensor],
        named_parameters: Sequence[tuple[str, nn.Parameter]],
        kl: th.Tensor,
    ):
        self.hessian_vector_product = hessian_vector_product
        self.params: list[nn.Parameter] = []
        grads = []
        for name, param in named_parameters:
            if "value" in name:
                continue
            (grad,) = th.autograd.grad(kl, param, create_graph=True, retain_graph=True, allow_unused=True)
            if grad is not None:
                self.params.append(param)
                grads.append(grad.reshape(-1))
        self.grad_kl = th.cat(grads)

    def __call__(self, vectors: th.Tensor) -> th.Tensor:
        return th.stack([self.hessian_vector_product(self.params, self.grad_kl, row) for row in vectors])
