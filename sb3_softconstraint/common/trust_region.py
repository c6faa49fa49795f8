"""Closed-form step for a linearised, trust-region constrained policy update.

Each policy update of "Reinforcement Learning from Imperfect Demonstrations under Soft Expert Guidance"
(Jing et al., AAAI 2020, Sec. 3.2) solves the linear/quadratic approximation of the constrained problem
(eq. *approx_objective*)::

    maximise_x   g.x
    subject to   b.x + c <= 0                 (linearised constraint)
                 0.5 * x' H x <= delta        (quadratic KL trust region)

with ``H`` positive definite (the Fisher information matrix), ``g`` the gradient of the reward surrogate,
``b`` the gradient of the constrained quantity (in the paper the MMD^2 distance to the demonstrations),
``c = constraint_now - threshold`` (positive means the constraint is currently violated) and ``delta``
the KL radius.  The same sub-problem is solved by Constrained Policy Optimization (Achiam et al.,
"Constrained Policy Optimization", ICML 2017, Sec. 6.1 and Appendix 10.2), so this module can be reused
by any CPO-style method.  Note that CPO writes the trust region as ``x' H x <= delta``; here it is
``0.5 x' H x <= delta``.

Inputs
------
The caller computes ``v = H^-1 g`` and ``w = H^-1 b`` (typically by conjugate gradient) and passes only
the scalars ``q = g.v``, ``r = g.w``, ``s = b.w``, ``c`` and ``delta``.  The returned step is
``x = alpha * v + beta * w``.

Derivation (dual, paper eqs. *dual* / *solution*)
-------------------------------------------------
With multipliers ``lam >= 0`` (trust region) and ``nu >= 0`` (linear constraint) the Lagrangian is
``L = g.x - nu (b.x + c) - lam (0.5 x'Hx - delta)``; stationarity gives ``x = (v - nu w) / lam`` and the
dual function, to be *minimised* over ``lam > 0, nu >= 0``, is::

    D(lam, nu) = (q - 2 nu r + nu^2 s) / (2 lam) - nu c + lam delta.

(The constant enters as ``- nu c``; writing ``+ nu c`` is a common sign slip and is inconsistent with the
minimiser below.)  For fixed ``lam`` the minimiser over ``nu`` is ``nu*(lam) = max(0, (lam c + r) / s)``.
With ``A = q - r^2 / s >= 0`` (Cauchy-Schwarz in the ``H^-1`` metric) and ``B = 2 delta - c^2 / s``::

    D(lam, nu*(lam)) = 0.5 (A / lam + B lam) - r c / s    where lam c + r > 0,
    D(lam, nu*(lam)) = q / (2 lam) + lam delta            where lam c + r <= 0.

This function of ``lam`` is convex, so its minimiser is either ``lam = sqrt(q / (2 delta))`` (when it lies in
the second region, i.e. when the plain TRPO step already satisfies the constraint, ``nu = 0``) or
``lam = sqrt(A / B)`` (constraint active, ``nu > 0``); the split point ``lam = -r / c`` is where both
coincide.  Substituting ``lam = sqrt(A / B)`` into ``x = (v - nu w) / lam`` gives the numerically convenient
form::

    x = -(c / s) w + sqrt(B / A) (v - (r / s) w),     i.e. alpha = sqrt(B / A), beta = -(c + r alpha) / s.

Geometrically (in the coordinates ``y = H^(1/2) x``, where the trust region is a ball): the first term
puts the step on the constraint hyperplane, the second moves within the hyperplane along the component
of the gradient orthogonal to ``b``, as far as the ball allows (``B`` is the squared radius of the slice
of the ball cut by the hyperplane, ``A`` the squared length of that gradient component).

Cases
-----
``"trpo"``
    ``s = 0`` (the constraint gradient is zero, so the step cannot change the constraint and it is
    ignored), or ``c <= 0`` and ``B <= 0`` (every point of the trust region satisfies the constraint).
    ``x = sqrt(2 delta / q) v``, ``lam = sqrt(q / (2 delta))``, ``nu = 0``.  If ``q = 0`` there is nothing
    to gain and ``x = 0`` (``lam = nu = 0``).
``"recovery"`` (paper eq. *recovery*)
    ``c > 0`` and ``B < 0``: no point of the trust region satisfies the linear constraint
    (``min b.x = -sqrt(2 delta s) > -c``).  The step is natural-gradient descent on the constrained quantity
    up to the trust-region boundary, ``x = -sqrt(2 delta / s) w`` (the minimiser of ``b.x`` over the
    trust region).  The problem is infeasible and its dual is unbounded, so ``lam = nu = nan``.
``"constrained"``
    Everything else (the feasible set is non-empty and the constraint cuts the trust region).  The
    solution of the dual described above; ``nu`` may be ``0`` (the TRPO step happens to be feasible).
    Degenerate boundaries:

    * ``q = 0`` (``g`` zero): any feasible point is optimal; return ``x = 0`` if ``c <= 0``
      and otherwise the smallest feasible step ``x = -(c / s) w``; ``lam = nu = 0``.
    * ``A ~ 0`` (``g`` parallel to ``b`` in the ``H^-1`` metric, and the TRPO step infeasible, so
      ``g = (r / s) b`` with ``r > 0``): the objective is ``(r / s) b.x``, maximised on the constraint
      hyperplane; return the smallest such step ``x = -(c / s) w``, ``lam = 0``, ``nu = r / s``.
    * ``B = 0`` (the hyperplane only touches the trust region, the feasible set is the single point
      ``x = -(c / s) w``): return that point; no finite multipliers exist (Slater's condition fails), so
      ``lam = nu = inf``.

Scale
-----
``b`` and ``c`` carry the units of the constrained quantity (MMD^2 here, whose scale varies by orders of
magnitude between tasks) and ``g`` those of the objective. Scaling ``b, c`` by ``k`` scales ``r`` by ``k``,
``s`` by ``k^2`` and ``w`` by ``k``; scaling ``g`` by ``m`` scales ``q`` by ``m^2``, ``r`` by ``m`` and ``v``
by ``m``. The problem, its case and the step ``x`` do not change, and neither does any decision here: every
comparison is between quantities of the same units (``c^2 / s`` with ``2 delta``, ``r^2 / s`` with ``q``, the
signs of ``c`` and ``c + alpha r``), and "zero" means exactly zero, or within a *relative* round-off ``eps`` of a
reference magnitude in the same units (``q_ref``, ``s_ref``, e.g. the Cauchy-Schwarz bounds ``|g| |v|`` and
``|b| |w|`` of conjugate-gradient solutions; without them ``r^2 / s`` for ``q`` and the larger of
``c^2 / (2 delta)`` and ``r^2 / q`` for ``s``). No absolute threshold is left: an absolute ``s <= 1e-8`` once
turned ``s = 1e-9, c = 1e-3`` (hopelessly violated) into a TRPO step that ignored the constraint.

Inputs are validated: all values must be finite, ``delta > 0``, ``eps >= 0``; ``q`` and ``s`` are
non-negative for positive definite ``H``; negative values within round-off (conjugate-gradient noise) are
clamped to zero and more negative values raise :class:`ValueError`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["ROUNDOFF_RTOL", "TrustRegionStep", "line_search_accepts", "trust_region_step"]

#: Default relative round-off tolerance: a quantity within this fraction of its reference magnitude (in its own
#: units, e.g. ``b.w`` against ``|b| |w|``) counts as zero. Relative, so it means the same at every scale.
ROUNDOFF_RTOL = 1e-8

# ``A = q - r^2 / s`` is computed with a cancellation error of a few ulps of ``q``; below this relative
# level the component of ``g`` orthogonal to ``b`` is indistinguishable from round-off.
_PARALLEL_RTOL = 64.0 * 2.220446049250313e-16


@dataclass(frozen=True)
class TrustRegionStep:
    """Solution of the linearised sub-problem, expressed as ``x = alpha * v + beta * w``.

    :param alpha: coefficient of ``v = H^-1 g``.
    :param beta: coefficient of ``w = H^-1 b``.
    :param case: ``"trpo"``, ``"constrained"`` or ``"recovery"`` (see the module docstring).
    :param lam: KL (trust-region) multiplier; ``nan`` in the recovery case, ``inf`` when no finite
        multiplier exists.
    :param nu: multiplier of the linear constraint; ``nan`` in the recovery case, ``inf`` when no finite
        multiplier exists.
    """

    alpha: float
    beta: float
    case: str
    lam: float
    nu: float

    def objective_change(self, q: float, r: float) -> float:
        """Predicted change of the linearised objective, ``g.x = alpha q + beta r``."""
        return self.alpha * q + self.beta * r

    def constraint_change(self, r: float, s: float) -> float:
        """Predicted change of the linearised constraint, ``b.x = alpha r + beta s``."""
        return self.alpha * r + self.beta * s

    def quadratic_kl(self, q: float, r: float, s: float) -> float:
        """Quadratic KL approximation of the step, ``0.5 x'Hx = 0.5 (alpha^2 q + 2 alpha beta r + beta^2 s)``."""
        return 0.5 * (self.alpha * self.alpha * q + 2.0 * self.alpha * self.beta * r + self.beta * self.beta * s)


def _reference(value: float | None, *candidates: float) -> float:
    """The reference magnitude a quantity's round-off is judged against: the given one, else the largest candidate."""
    if value is not None:
        return abs(float(value))
    return max([0.0, *(candidate for candidate in candidates if math.isfinite(candidate))])


def _validate(
    q: float, r: float, s: float, c: float, delta: float, eps: float, q_ref: float | None, s_ref: float | None
) -> tuple[float, float]:
    """Check the inputs and return ``(q, s)`` with round-off (values within ``eps`` of their reference) set to zero."""
    values = {"q": q, "r": r, "s": s, "c": c, "delta": delta, "eps": eps}
    values.update({name: ref for name, ref in (("q_ref", q_ref), ("s_ref", s_ref)) if ref is not None})
    for name, value in values.items():
        if not math.isfinite(value):
            raise ValueError(f"{name} must be finite, got {value!r}")
    if delta <= 0.0:
        raise ValueError(f"delta (trust-region radius) must be positive, got {delta!r}")
    if eps < 0.0:
        raise ValueError(f"eps must be non-negative, got {eps!r}")
    # Each of q and s in its own units: q against r^2 / s, s against c^2 / (2 delta) and r^2 / q, the quantities it
    # is compared with below (or the caller's references). Every threshold is thus invariant under b, c -> k b, k c
    # (r -> k r, s -> k^2 s) and g -> m g (q -> m^2 q, r -> m r).
    references = {
        "q": _reference(q_ref, r * r / s if s > 0.0 else 0.0),
        "s": _reference(s_ref, c * c / (2.0 * delta), r * r / q if q > 0.0 else 0.0),
    }
    cleaned = []
    for name, value in (("q", float(q)), ("s", float(s))):
        tolerance = eps * references[name]
        if value < -tolerance:
            raise ValueError(
                f"{name} = {value!r} is negative beyond round-off (eps = {eps!r} times its reference magnitude "
                f"{references[name]!r}); a positive definite H implies g'H^-1 g >= 0 and b'H^-1 b >= 0"
            )
        # Without a caller's reference only an exact zero (or negative round-off) counts as zero: a small positive
        # s with a comparable c is a small-scale constraint, not a missing one.
        explicit = (q_ref if name == "q" else s_ref) is not None
        cleaned.append(0.0 if value <= 0.0 or (explicit and value <= tolerance) else value)
    return cleaned[0], cleaned[1]


def _trpo(q: float, delta: float) -> TrustRegionStep:
    """Unconstrained trust-region (TRPO) step ``x = sqrt(2 delta / q) v``."""
    if q <= 0.0:
        return TrustRegionStep(alpha=0.0, beta=0.0, case="trpo", lam=0.0, nu=0.0)
    return TrustRegionStep(alpha=math.sqrt(2.0 * delta / q), beta=0.0, case="trpo", lam=math.sqrt(q / (2.0 * delta)), nu=0.0)


def trust_region_step(
    q: float,
    r: float,
    s: float,
    c: float,
    delta: float,
    eps: float = ROUNDOFF_RTOL,
    *,
    q_ref: float | None = None,
    s_ref: float | None = None,
) -> TrustRegionStep:
    """Solve ``max g.x  s.t.  b.x + c <= 0,  0.5 x'Hx <= delta`` in closed form.

    :param q: ``g' H^-1 g`` (>= 0).
    :param r: ``g' H^-1 b``.
    :param s: ``b' H^-1 b`` (>= 0).
    :param c: current constraint value minus its threshold (positive: currently violated).
    :param delta: trust-region radius (> 0) of the quadratic KL model ``0.5 x'Hx``.
    :param eps: *relative* round-off tolerance. ``q`` and ``s`` within ``eps`` times their reference magnitude of
        zero are round-off: negative values there are clamped to zero, more negative ones raise. Scale-free: the
        case and the step ``x`` do not change when ``b, c`` are scaled together or ``g`` is scaled.
    :param q_ref: reference magnitude of ``q`` in its own units; for a conjugate-gradient ``v`` the
        Cauchy-Schwarz bound ``|g| |v|`` is the natural one, and ``q <= eps * q_ref`` (``g`` numerically
        orthogonal to its own solve) then counts as ``g = 0``. None: ``r^2 / s``, and only ``q <= 0`` is zero.
    :param s_ref: reference magnitude of ``s``, likewise (``|b| |w|``); None: the larger of ``c^2 / (2 delta)``
        and ``r^2 / q``, and only ``s <= 0`` is zero.
    :return: :class:`TrustRegionStep`; the step is ``alpha * H^-1 g + beta * H^-1 b``.
    :raises ValueError: on non-finite inputs, ``delta <= 0``, ``eps < 0`` or ``q``/``s`` negative beyond round-off.
    """
    q, s = _validate(q, r, s, c, delta, eps, q_ref, s_ref)
    r, c, delta = float(r), float(c), float(delta)

    if s == 0.0:
        # b = 0 (or round-off of it): the step cannot influence the constraint, so it is ignored.
        return _trpo(q, delta)

    slice_sq = 2.0 * delta - c * c / s  # B: squared (H-metric) radius of the ball's slice by the hyperplane.
    if c > 0.0 and slice_sq < 0.0:
        # The hyperplane b.x = -c misses the trust region: no feasible step; reduce the constraint instead.
        return TrustRegionStep(alpha=0.0, beta=-math.sqrt(2.0 * delta / s), case="recovery", lam=math.nan, nu=math.nan)
    if c <= 0.0 and slice_sq <= 0.0:
        # The hyperplane lies outside the trust region on the infeasible side: the constraint is irrelevant.
        return _trpo(q, delta)

    if q == 0.0:
        # g = 0 (or round-off of it): nothing to gain; take the smallest feasible step.
        beta = 0.0 if c <= 0.0 else -c / s
        return TrustRegionStep(alpha=0.0, beta=beta, case="constrained", lam=0.0, nu=0.0)

    alpha_trpo = math.sqrt(2.0 * delta / q)
    if c + alpha_trpo * r <= 0.0:
        # Dual minimiser in the region lam c + r <= 0: nu = 0 and the TRPO step is feasible.
        return TrustRegionStep(alpha=alpha_trpo, beta=0.0, case="constrained", lam=1.0 / alpha_trpo, nu=0.0)

    # Constraint active at the optimum (nu > 0).
    ortho_sq = max(q - r * r / s, 0.0)  # A: squared H^-1-length of the part of g orthogonal to b.
    if ortho_sq <= _PARALLEL_RTOL * q:
        # g parallel to b: any point of the hyperplane inside the ball is optimal; take the smallest.
        alpha, lam, nu = 0.0, 0.0, max(r / s, 0.0)
    elif slice_sq <= 0.0:
        # The hyperplane is tangent to the ball: the single feasible point; multipliers are unbounded.
        alpha, lam, nu = 0.0, math.inf, math.inf
    else:
        alpha = math.sqrt(slice_sq / ortho_sq)
        lam = math.sqrt(ortho_sq / slice_sq)
        nu = max((lam * c + r) / s, 0.0)
    beta = -(c + r * alpha) / s
    return TrustRegionStep(alpha=alpha, beta=beta, case="constrained", lam=lam, nu=nu)


def line_search_accepts(case: str, reward_gain: float, constraint_change: float, kl: float, c: float, delta: float) -> bool:
    """CPO's acceptance rule for one backtracking point of a step returned by :func:`trust_region_step`.

    ``reward_gain`` and ``constraint_change`` are the changes of the reward and constraint surrogates at the
    point (the latter the predicted change of the constrained quantity), ``kl`` the mean KL to the current
    policy, ``c`` and ``delta`` as in :func:`trust_region_step`. A point is accepted when

    * ``kl <= delta``, and
    * ``"recovery"``: the constraint surrogate decreases (``constraint_change < 0``); the reward is not looked at;
    * otherwise: ``constraint_change <= max(-c, 0)`` (the linearised constraint stays satisfied, or at least does
      not get worse while it is violated) and, **only when the current policy satisfies the constraint**
      (``c <= 0``), the reward surrogate improves (``reward_gain > 0``). While ``c > 0`` the optimum of the
      linearised problem may lower the reward surrogate (it has to move onto the constraint hyperplane), and
      asking for a reward gain there would reject it at every backtracking point (Achiam et al. 2017;
      safety-starter-agents' CPO). A ``"trpo"`` step with ``c > 0`` only arises when the constraint gradient is
      zero (the step cannot change the constraint) and is TRPO's step: it keeps TRPO's reward-gain rule.

    Every comparison is with zero, with ``-c`` or with ``delta``, each in its own units, so the rule is invariant
    under any rescaling of the constraint (``b`` and ``c`` by the same factor) or of the objective. A non-finite
    value rejects the point.
    """
    values = (reward_gain, constraint_change, kl)
    if not all(math.isfinite(value) for value in values) or not kl <= delta:
        return False
    if case == "recovery":
        return constraint_change < 0.0
    if constraint_change > max(-c, 0.0):
        return False
    return (c > 0.0 and case != "trpo") or reward_gain > 0.0
