"""Tests of the closed-form trust-region step against independent numerical solvers (scipy).

Every random instance is solved three ways that do not use the closed form:

* the primal ``max g.x  s.t.  b.x + c <= 0, 0.5 x'Hx <= delta`` by SLSQP from several starts;
* the feasibility problem ``min b.x  s.t.  0.5 x'Hx <= delta`` (and ``max b.x``) by SLSQP;
* the dual ``min_{lam > 0, nu >= 0} D(lam, nu)`` by a dense grid probe and bound-constrained SLSQP.

SLSQP works on a whitened, unit-scaled copy of the problem: with ``H = L L'`` and
``z = L'x / sqrt(2 delta)`` the trust region is the unit ball and the objective and constraint normals
are unit vectors, so its tolerances are meaningful for every instance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest
from scipy.optimize import minimize

from sb3_softconstraint.common.trust_region import TrustRegionStep, line_search_accepts, trust_region_step

N_PER_CATEGORY = 60  # four categories of c -> 240 instances
BOUNDARY_SKIP = 1e-6  # instances this close to a feasibility boundary are regenerated
OBJ_RTOL = 1e-6
OBJ_SMALL = 1e-3  # floor (in units of sqrt(2 delta q)) for the relative objective tolerance


@dataclass
class Instance:
    """One random problem, its closed-form step and the numerical references."""

    H: np.ndarray
    g: np.ndarray
    b: np.ndarray
    c: float
    delta: float
    q: float
    r: float
    s: float
    v: np.ndarray
    w: np.ndarray
    step: TrustRegionStep
    x: np.ndarray
    feasible: bool  # some point of the trust region satisfies b.x + c <= 0 (numerical)
    all_feasible: bool  # every point of the trust region does (numerical)
    min_bx: float  # numerical min of b.x over the trust region
    opt: float | None  # numerical optimum g.x of the primal (None if infeasible)
    x_opt: np.ndarray | None


# ---------------------------------------------------------------------------------------------------------
# Independent numerical solvers on the whitened problem  max gh.z  s.t.  bh.z + ch <= 0,  |z|^2 <= 1
# ---------------------------------------------------------------------------------------------------------
def _ball_con() -> dict[str, Any]:
    return {"type": "ineq", "fun": lambda z: 1.0 - z @ z, "jac": lambda z: -2.0 * z}


def _slsqp(fun: Any, jac: Any, cons: list[dict[str, Any]], starts: list[np.ndarray]) -> list[np.ndarray]:
    out = []
    for z0 in starts:
        res = minimize(fun, z0, jac=jac, constraints=cons, method="SLSQP", options={"ftol": 1e-15, "maxiter": 500})
        out.append(np.asarray(res.x, dtype=float))
    return out


def _min_linear_over_ball(a: np.ndarray, rng: np.random.Generator) -> float:
    """Numerically minimise a.z over the unit ball (a of unit length)."""
    n = a.size
    starts = [0.5 * rng.standard_normal(n) / math.sqrt(n)]
    zs = _slsqp(lambda z: a @ z, lambda z: a, [_ball_con()], starts)
    vals = [a @ z / max(1.0, math.sqrt(z @ z)) for z in zs]  # rescale into the ball: an upper bound on the min
    return float(min(vals))


def _solve_primal(gh: np.ndarray, bh: np.ndarray, ch: float, rng: np.random.Generator) -> tuple[float, np.ndarray] | None:
    """Numerically maximise gh.z s.t. bh.z + ch <= 0, |z| <= 1; best feasible result or None."""
    n = gh.size
    cons = [_ball_con(), {"type": "ineq", "fun": lambda z: -(bh @ z + ch), "jac": lambda z: -bh}]
    starts = [0.7 * gh, -0.7 * bh, 0.5 * rng.standard_normal(n) / math.sqrt(n)]
    best: tuple[float, np.ndarray] | None = None
    for z in _slsqp(lambda z: -(gh @ z), lambda z: -gh, cons, starts):
        if z @ z <= 1.0 + 1e-10 and bh @ z + ch <= 1e-10:
            val = float(gh @ z)
            if best is None or val > best[0]:
                best = (val, z)
    return best


def _draw_c_hat(category: int, rng: np.random.Generator) -> float:
    """Normalised constraint offset c / sqrt(2 delta s); the feasibility boundaries are at -1 and +1."""
    near = rng.random() < 0.4  # 40 % of draws close to a boundary (but never within BOUNDARY_SKIP)
    gap = 10.0 ** rng.uniform(-5.0, -1.0) if near else None
    if category == 0:  # c <= 0, whole trust region feasible
        return -1.0 - gap if gap else rng.uniform(-3.0, -1.0)
    if category == 1:  # c <= 0, constraint cuts the trust region
        return -1.0 + gap if gap else rng.uniform(-1.0, 0.0)
    if category == 2:  # 0 < c < sqrt(2 delta s)
        return 1.0 - gap if gap else rng.uniform(0.0, 1.0)
    return 1.0 + gap if gap else rng.uniform(1.0, 3.0)  # infeasible


def _make_instance(category: int, rng: np.random.Generator) -> Instance | None:
    n = int(rng.integers(2, 9))
    a = rng.standard_normal((n, n))
    H = a @ a.T + 0.1 * np.eye(n)
    g = rng.standard_normal(n) * 10.0 ** rng.uniform(-2.0, 2.0)
    b = rng.standard_normal(n) * 10.0 ** rng.uniform(-2.0, 2.0)
    delta = float(rng.uniform(1e-3, 1e-1))
    v = np.linalg.solve(H, g)
    w = np.linalg.solve(H, b)
    q, r, s = float(g @ v), float(g @ w), float(b @ w)
    c = float(_draw_c_hat(category, rng) * math.sqrt(2.0 * delta * s))

    # Whitening: H = L L', y = L'x, z = y / sqrt(2 delta); g.x = gt.y with gt = L^-1 g.
    chol = np.linalg.cholesky(H)
    gt = np.linalg.solve(chol, g)
    bt = np.linalg.solve(chol, b)
    gh, bh = gt / np.linalg.norm(gt), bt / np.linalg.norm(bt)
    radius = math.sqrt(2.0 * delta)
    ch = c / (radius * np.linalg.norm(bt))

    min_bz = _min_linear_over_ball(bh, rng)
    max_bz = -_min_linear_over_ball(-bh, rng)
    if abs(min_bz + ch) < BOUNDARY_SKIP or abs(max_bz + ch) < BOUNDARY_SKIP:
        return None
    feasible = min_bz + ch <= 0.0
    all_feasible = max_bz + ch <= 0.0

    opt, x_opt = None, None
    if feasible:
        sol = _solve_primal(gh, bh, ch, rng)
        assert sol is not None, "SLSQP found no feasible point of a feasible instance"
        val, z = sol
        opt = val * radius * float(np.linalg.norm(gt))
        x_opt = np.linalg.solve(chol.T, radius * z)

    step = trust_region_step(q, r, s, c, delta)
    x = step.alpha * v + step.beta * w
    min_bx = min_bz * radius * float(np.linalg.norm(bt))
    return Instance(H, g, b, c, delta, q, r, s, v, w, step, x, feasible, all_feasible, min_bx, opt, x_opt)


@pytest.fixture(scope="module")
def instances() -> list[Instance]:
    rng = np.random.default_rng(20200207)
    out: list[Instance] = []
    for category in range(4):
        made = 0
        while made < N_PER_CATEGORY:
            inst = _make_instance(category, rng)
            if inst is not None:
                out.append(inst)
                made += 1
    return out


def _obj_scale(inst: Instance) -> float:
    return max(abs(inst.opt), OBJ_SMALL * math.sqrt(2.0 * inst.delta * inst.q))


def _assert_feasible(inst: Instance) -> None:
    con = inst.b @ inst.x + inst.c
    assert con <= 1e-6 * math.sqrt(2.0 * inst.delta * inst.s), f"constraint violated: b.x + c = {con}"
    kl = 0.5 * inst.x @ inst.H @ inst.x
    assert kl <= inst.delta * (1.0 + 1e-6), f"trust region violated: {kl} > {inst.delta}"


def _dual(inst: Instance, lam: float, nu: float) -> float:
    """Dual function max_x L(x, lam, nu), L = g.x - nu (b.x + c) - lam (0.5 x'Hx - delta), from the vectors."""
    d = inst.g - nu * inst.b
    return float(d @ np.linalg.solve(inst.H, d) / (2.0 * lam) - nu * inst.c + lam * inst.delta)


# ---------------------------------------------------------------------------------------------------------
# Random instances
# ---------------------------------------------------------------------------------------------------------
def test_case_counts(instances: list[Instance]) -> None:
    counts = {case: sum(inst.step.case == case for inst in instances) for case in ("trpo", "constrained", "recovery")}
    assert sum(counts.values()) == len(instances) >= 200
    for case, count in counts.items():
        assert count >= 30, f"{case}: only {count} instances"
    # both kinds of 'constrained' solution occur: constraint active and TRPO step already feasible
    active = sum(inst.step.case == "constrained" and inst.step.nu > 0 for inst in instances)
    inactive = sum(inst.step.case == "constrained" and inst.step.nu == 0 for inst in instances)
    assert active >= 30 and inactive >= 10, (active, inactive)


def test_case_matches_numerical_feasibility(instances: list[Instance]) -> None:
    for inst in instances:
        assert (inst.step.case == "recovery") == (not inst.feasible)
        assert (inst.step.case == "trpo") == inst.all_feasible


def test_primal_optimality(instances: list[Instance]) -> None:
    for inst in instances:
        if not inst.feasible:
            continue
        _assert_feasible(inst)
        ours = float(inst.g @ inst.x)
        scale = _obj_scale(inst)
        assert abs(ours - inst.opt) <= OBJ_RTOL * scale, (inst.step, ours, inst.opt)
        # the optimum is unique here (linear objective on a strictly convex set, g not parallel to b)
        chol = np.linalg.cholesky(inst.H)
        dist = np.linalg.norm(chol.T @ (inst.x - inst.x_opt)) / math.sqrt(2.0 * inst.delta)
        assert dist <= 1e-3, (inst.step, dist)


def test_recovery_minimises_constraint(instances: list[Instance]) -> None:
    for inst in instances:
        if inst.step.case != "recovery":
            continue
        assert inst.step.alpha == 0.0
        bx = float(inst.b @ inst.x)
        assert abs(bx - inst.min_bx) <= OBJ_RTOL * abs(inst.min_bx), (bx, inst.min_bx)
        kl = 0.5 * inst.x @ inst.H @ inst.x
        assert kl == pytest.approx(inst.delta, rel=1e-9)
        assert math.isnan(inst.step.lam) and math.isnan(inst.step.nu)


def test_strong_duality_and_dual_optimality(instances: list[Instance]) -> None:
    checked = 0
    for inst in instances:
        if inst.step.case == "recovery":
            continue
        lam, nu = inst.step.lam, inst.step.nu
        assert lam > 0.0 and math.isfinite(lam) and nu >= 0.0 and math.isfinite(nu)
        # KKT form of the step: x = (v - nu w) / lam
        np.testing.assert_allclose(inst.x, (inst.v - nu * inst.w) / lam, rtol=1e-9, atol=1e-12 * np.linalg.norm(inst.x))
        scale = _obj_scale(inst)
        d_ours = _dual(inst, lam, nu)
        assert abs(d_ours - inst.opt) <= OBJ_RTOL * scale, (d_ours, inst.opt)

        # numerical minimisation of the dual, in units lam0 = sqrt(q / 2 delta), nu0 = sqrt(q / s)
        lam0, nu0 = math.sqrt(inst.q / (2.0 * inst.delta)), math.sqrt(inst.q / inst.s)
        unit = math.sqrt(2.0 * inst.delta * inst.q)

        def dual_scaled(p: np.ndarray, inst: Instance = inst, lam0: float = lam0, nu0: float = nu0, unit: float = unit) -> Any:
            la, mu = p[0] * lam0, p[1] * nu0
            quad = inst.q - 2.0 * mu * inst.r + mu * mu * inst.s
            val = quad / (2.0 * la) - mu * inst.c + la * inst.delta
            d_la = -quad / (2.0 * la * la) + inst.delta
            d_mu = (mu * inst.s - inst.r) / la - inst.c
            return val / unit, np.array([d_la * lam0, d_mu * nu0]) / unit

        # a cheap dense probe around our multipliers (log-spaced lam, nu including the boundary nu = 0) ...
        grid_lam = lam * np.exp(np.linspace(-2.0, 2.0, 41))
        grid_nu = np.concatenate([[0.0], (nu if nu > 0 else nu0) * np.exp(np.linspace(-2.0, 2.0, 40))])
        la, mu = np.meshgrid(grid_lam, grid_nu)
        grid = (inst.q - 2.0 * mu * inst.r + mu * mu * inst.s) / (2.0 * la) - mu * inst.c + la * inst.delta
        best = float(grid.min())
        # ... and a local optimiser from generic and nearby starts (only where the constraint matters)
        if inst.step.case == "constrained":
            # (bound-constrained SLSQP: in this environment scipy's L-BFGS-B costs milliseconds per iteration)
            for p0 in ([1.0, 1.0], [0.3, 3.0], [1.3 * lam / lam0, 0.7 * nu / nu0 + 0.1]):
                res = minimize(
                    dual_scaled,
                    np.array(p0),
                    jac=True,
                    method="SLSQP",
                    bounds=[(1e-8, None), (0.0, None)],
                    options={"ftol": 1e-14},
                )
                best = min(best, float(res.fun) * unit)
        assert best >= d_ours - OBJ_RTOL * scale, (best, d_ours)
        checked += 1
    assert checked >= 150


# ---------------------------------------------------------------------------------------------------------
# Edge cases
# ---------------------------------------------------------------------------------------------------------
def _random_problem(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    a = rng.standard_normal((n, n))
    return a @ a.T + 0.1 * np.eye(n), rng.standard_normal(n), rng.standard_normal(n)


@pytest.mark.parametrize("c", [-1.0, 0.0, 0.5])
def test_zero_constraint_gradient_gives_trpo(c: float) -> None:
    H, g, _ = _random_problem(5, 1)
    delta = 0.02
    v = np.linalg.solve(H, g)
    q = float(g @ v)
    step = trust_region_step(q, 0.0, 0.0, c, delta)
    x = step.alpha * v + step.beta * 0.0
    assert step.case == "trpo" and step.beta == 0.0 and step.nu == 0.0
    # TRPO optimum of max g.x s.t. 0.5 x'Hx <= delta: on the boundary, value sqrt(2 delta q) (Cauchy-Schwarz)
    assert 0.5 * x @ H @ x == pytest.approx(delta, rel=1e-12)
    assert g @ x == pytest.approx(math.sqrt(2.0 * delta * q), rel=1e-12)


def test_zero_objective_gradient() -> None:
    H, _, b = _random_problem(4, 2)
    delta = 0.05
    w = np.linalg.solve(H, b)
    s = float(b @ w)
    edge = math.sqrt(2.0 * delta * s)
    # whole region feasible / constraint cutting with c <= 0: x = 0 is optimal and feasible
    for c in (-2.0 * edge, -0.5 * edge, 0.0):
        step = trust_region_step(0.0, 0.0, s, c, delta)
        assert step.alpha == 0.0 and step.beta == 0.0 and step.case in ("trpo", "constrained")
    # currently violated but fixable: some feasible point inside the trust region
    step = trust_region_step(0.0, 0.0, s, 0.5 * edge, delta)
    x = step.beta * w
    assert step.case == "constrained" and step.alpha == 0.0
    assert b @ x + 0.5 * edge <= 1e-12 * edge and 0.5 * x @ H @ x <= delta
    # infeasible: recovery
    step = trust_region_step(0.0, 0.0, s, 2.0 * edge, delta)
    assert step.case == "recovery"
    assert 0.5 * (step.beta * w) @ H @ (step.beta * w) == pytest.approx(delta, rel=1e-12)


@pytest.mark.parametrize("seed", range(6))
def test_c_exactly_zero(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    H, g, b = _random_problem(int(rng.integers(2, 9)), 100 + seed)
    delta = 0.01
    v, w = np.linalg.solve(H, g), np.linalg.solve(H, b)
    q, r, s = float(g @ v), float(g @ w), float(b @ w)
    step = trust_region_step(q, r, s, 0.0, delta)
    assert step.case == "constrained"
    x = step.alpha * v + step.beta * w
    assert b @ x <= 1e-12 * math.sqrt(2.0 * delta * s)
    assert 0.5 * x @ H @ x <= delta * (1.0 + 1e-12)
    chol = np.linalg.cholesky(H)
    gt, bt = np.linalg.solve(chol, g), np.linalg.solve(chol, b)
    sol = _solve_primal(gt / np.linalg.norm(gt), bt / np.linalg.norm(bt), 0.0, rng)
    assert sol is not None
    opt = sol[0] * math.sqrt(2.0 * delta) * float(np.linalg.norm(gt))
    assert abs(g @ x - opt) <= OBJ_RTOL * max(abs(opt), OBJ_SMALL * math.sqrt(2.0 * delta * q))


def test_single_feasible_point() -> None:
    # c^2 / s == 2 delta exactly (all values exact in binary): the hyperplane touches the ball at one point
    q, r, s, c, delta = 3.0, 1.25, 2.0, 1.0, 0.25
    step = trust_region_step(q, r, s, c, delta)
    assert step.case == "constrained"
    assert step.constraint_change(r, s) + c == pytest.approx(0.0, abs=1e-15)
    assert step.quadratic_kl(q, r, s) == pytest.approx(delta, rel=1e-15)
    assert step.objective_change(q, r) == pytest.approx(-c * r / s, rel=1e-15)


@pytest.mark.parametrize("k", [2.0, -2.0])
def test_objective_parallel_to_constraint(k: float) -> None:
    H, _, b = _random_problem(6, 3)
    g = k * b
    delta = 0.03
    v, w = np.linalg.solve(H, g), np.linalg.solve(H, b)
    q, r, s = float(g @ v), float(g @ w), float(b @ w)
    c = 0.5 * math.sqrt(2.0 * delta * s)
    step = trust_region_step(q, r, s, c, delta)
    x = step.alpha * v + step.beta * w
    assert step.case == "constrained" and np.all(np.isfinite(x))
    assert b @ x + c <= 1e-9 * c and 0.5 * x @ H @ x <= delta * (1.0 + 1e-9)
    # objective k b.x: for k > 0 maximal on the hyperplane b.x = -c, for k < 0 at min b.x = -sqrt(2 delta s)
    expected = -k * c if k > 0 else -k * math.sqrt(2.0 * delta * s)
    assert g @ x == pytest.approx(expected, rel=1e-9)
    # nearly parallel: still finite, feasible and (near) optimal
    g2 = g + 1e-9 * np.random.default_rng(4).standard_normal(6)
    v2 = np.linalg.solve(H, g2)
    q2, r2 = float(g2 @ v2), float(g2 @ w)
    step2 = trust_region_step(q2, r2, s, c, delta)
    x2 = step2.alpha * v2 + step2.beta * w
    assert np.all(np.isfinite(x2))
    assert b @ x2 + c <= 1e-6 * c and 0.5 * x2 @ H @ x2 <= delta * (1.0 + 1e-6)
    assert g2 @ x2 == pytest.approx(expected, rel=1e-6)


def test_tiny_negative_values_are_clamped() -> None:
    # round-off relative to a reference magnitude in the same units (see test_round_off_is_judged_...)
    step = trust_region_step(-1e-12, 0.0, 1.0, -1.0, 0.01, q_ref=1.0)
    assert step.alpha == 0.0 and step.beta == 0.0
    step = trust_region_step(1.0, 0.0, -1e-12, 0.0, 0.01, s_ref=1.0)
    assert step.case == "trpo" and step.alpha == pytest.approx(math.sqrt(0.02))


@pytest.mark.parametrize(
    "args",
    [
        (math.nan, 0.0, 1.0, 0.0, 0.01),
        (1.0, math.inf, 1.0, 0.0, 0.01),
        (1.0, 0.0, 1.0, -math.inf, 0.01),
        (1.0, 0.0, math.nan, 0.0, 0.01),
        (1.0, 0.0, 1.0, 0.0, math.inf),
        (1.0, 0.0, 1.0, 0.0, 0.0),
        (1.0, 0.0, 1.0, 0.0, -0.1),
        (-1.0, 0.0, 1.0, 0.0, 0.01),
        (1.0, 0.0, -1.0, 0.0, 0.01),
    ],
)
def test_invalid_input_raises(args: tuple[float, float, float, float, float]) -> None:
    with pytest.raises(ValueError):
        trust_region_step(*args)


def test_invalid_eps_raises() -> None:
    with pytest.raises(ValueError):
        trust_region_step(1.0, 0.0, 1.0, 0.0, 0.01, eps=-1.0)
    with pytest.raises(ValueError):
        trust_region_step(1.0, 0.0, 1.0, 0.0, 0.01, eps=math.nan)


# ---------------------------------------------------------------------------------------------------------
# The line search's acceptance rule (CPO): reward gain only while the constraint holds
# ---------------------------------------------------------------------------------------------------------
def _backtrack(step: TrustRegionStep, q: float, r: float, s: float, c: float, delta: float) -> int | None:
    """First of the points 0.8^j x (j < 10) accepted on the exact linear / quadratic model, or None."""
    for j in range(10):
        k = 0.8**j
        gain, change = k * step.objective_change(q, r), k * step.constraint_change(r, s)
        kl = k * k * step.quadratic_kl(q, r, s) * (1.0 - 1e-12)  # the model's boundary, not beyond it by round-off
        if line_search_accepts(step.case, gain, change, kl, c, delta):
            return j
    return None


def test_violated_feasible_step_lowering_the_reward_is_accepted() -> None:
    """The issue's instance: q = 1, r = 0.9, s = 1, c = 0.9 sqrt(2 delta s) gives g.x = -0.088 < 0 at the
    optimum of the linearised problem; CPO takes it (b.x = -c <= max(-c, 0))."""
    q, r, s, delta = 1.0, 0.9, 1.0, 0.01
    c = 0.9 * math.sqrt(2.0 * delta * s)
    step = trust_region_step(q, r, s, c, delta)
    assert step.case == "constrained"
    assert step.objective_change(q, r) == pytest.approx(-0.62 * math.sqrt(2.0 * delta), rel=1e-12)  # -0.0877
    assert step.constraint_change(r, s) == pytest.approx(-c, rel=1e-12)
    assert _backtrack(step, q, r, s, c, delta) == 0
    # the rule in isolation: c > 0 needs no reward gain, but no MMD^2 increase and the KL
    assert line_search_accepts("constrained", -1.0, -1e-3, delta, c, delta)
    assert line_search_accepts("constrained", -1.0, 0.0, delta, c, delta)
    assert not line_search_accepts("constrained", 1.0, 1e-9, delta, c, delta)
    assert not line_search_accepts("constrained", 1.0, -1e-3, delta * (1 + 1e-9), c, delta)


def test_satisfied_constraint_needs_a_reward_gain() -> None:
    q, r, s, delta = 1.0, 0.9, 1.0, 0.01
    c = -0.5 * math.sqrt(2.0 * delta * s)  # satisfied, the constraint cuts the trust region
    step = trust_region_step(q, r, s, c, delta)
    assert step.case == "constrained" and step.nu > 0 and step.objective_change(q, r) > 0
    assert _backtrack(step, q, r, s, c, delta) == 0
    slack = -c
    assert line_search_accepts("constrained", 1e-6, slack, delta, c, delta)
    assert not line_search_accepts("constrained", -1e-6, 0.0, delta, c, delta)
    assert not line_search_accepts("constrained", 0.0, 0.0, delta, c, delta)
    assert not line_search_accepts("constrained", 1.0, slack * (1 + 1e-9), delta, c, delta)
    assert not line_search_accepts("trpo", -1e-6, -1.0, delta, c, delta)
    # a TRPO step (b = 0) while violated keeps TRPO's rule
    assert not line_search_accepts("trpo", -1e-6, 0.0, delta, 1.0, delta)
    assert line_search_accepts("trpo", 1e-6, 0.0, delta, 1.0, delta)


def test_recovery_needs_a_constraint_decrease_only() -> None:
    delta = 0.01
    assert line_search_accepts("recovery", -5.0, -1e-12, delta, 1.0, delta)
    assert not line_search_accepts("recovery", 5.0, 0.0, delta, 1.0, delta)
    assert not line_search_accepts("recovery", 5.0, -1.0, 2 * delta, 1.0, delta)
    for bad in (math.nan, math.inf):
        assert not line_search_accepts("recovery", 0.0, -1.0, bad, 1.0, delta)
        assert not line_search_accepts("constrained", bad, -1.0, 0.0, 1.0, delta)


# ---------------------------------------------------------------------------------------------------------
# Scale invariance: b carries MMD^2 units, g the reward surrogate's, both vary by orders of magnitude
# ---------------------------------------------------------------------------------------------------------
def _same_up_to(value: float, reference: float) -> bool:
    if math.isnan(reference) or math.isinf(reference):
        return (math.isnan(value) and math.isnan(reference)) or value == reference
    return value == pytest.approx(reference, rel=1e-9, abs=1e-300)


@pytest.mark.parametrize("k", [1e-6, 1e6])
def test_rescaled_constraint_gives_the_same_steps(instances: list[Instance], k: float) -> None:
    """b, c -> k b, k c (r -> k r, s -> k^2 s, w -> k w): the same case and the same step x, so alpha and lam
    are unchanged and beta, nu scale by 1 / k."""
    for inst in instances:
        ref = inst.step
        step = trust_region_step(inst.q, k * inst.r, k * k * inst.s, k * inst.c, inst.delta)
        assert step.case == ref.case, (k, ref, step)
        assert _same_up_to(step.alpha, ref.alpha) and _same_up_to(step.lam, ref.lam), (ref, step)
        assert _same_up_to(step.beta * k, ref.beta) and _same_up_to(step.nu * k, ref.nu), (ref, step)


@pytest.mark.parametrize("m", [1e-6, 1e6])
def test_rescaled_objective_gives_the_same_steps(instances: list[Instance], m: float) -> None:
    """g -> m g (q -> m^2 q, r -> m r, v -> m v): the same case and step, alpha scales by 1 / m, lam and nu by m."""
    for inst in instances:
        ref = inst.step
        step = trust_region_step(m * m * inst.q, m * inst.r, inst.s, inst.c, inst.delta)
        assert step.case == ref.case, (m, ref, step)
        assert _same_up_to(step.alpha * m, ref.alpha) and _same_up_to(step.beta, ref.beta), (ref, step)
        assert _same_up_to(step.lam / m, ref.lam) and _same_up_to(step.nu / m, ref.nu), (ref, step)


def test_tiny_constraint_scale_is_not_ignored() -> None:
    """The issue's instance: s = 1e-9 with c = 1e-3 is hopelessly violated (c^2 / s = 1000 > 2 delta): recovery."""
    step = trust_region_step(1.0, 0.0, 1e-9, 1e-3, 0.01)
    assert step.case == "recovery" and step.beta == pytest.approx(-math.sqrt(0.02 / 1e-9))
    # satisfied with room to spare: the constraint is irrelevant, whatever the scale
    assert trust_region_step(1.0, 0.0, 1e-9, -1e-3, 0.01).case == "trpo"
    # a tiny reward gradient is still a gradient
    step = trust_region_step(1e-14, 0.0, 1.0, -1.0, 0.01)
    assert step.case == "trpo" and step.alpha == pytest.approx(math.sqrt(0.02 / 1e-14))


def test_round_off_is_judged_against_reference_magnitudes() -> None:
    # negative round-off, judged against the quantities q and s are compared with (r^2 / s; c^2 / (2 delta), r^2 / q)
    step = trust_region_step(1.0, 1e-3, -1e-16, -0.1, 0.01)
    assert step.case == "trpo" and step.beta == 0.0
    with pytest.raises(ValueError):
        trust_region_step(1.0, 1e-3, -1e-3, -0.1, 0.01)
    # explicit references (the Cauchy-Schwarz bounds |g||v|, |b||w| of conjugate-gradient solutions): a value within
    # eps of them is zero, at any scale
    for k in (1e-6, 1.0, 1e6):
        step = trust_region_step(1.0, 0.0, 1e-12 * k * k, 0.5 * k, 0.01, s_ref=k * k)
        assert step.case == "trpo", k
        step = trust_region_step(1e-12 * k * k, 0.0, 1.0, -1.0, 0.01, q_ref=k * k)
        assert step.alpha == 0.0 and step.beta == 0.0, k
        step = trust_region_step(-1e-12 * k * k, 0.0, 1.0, -1.0, 0.01, q_ref=k * k)
        assert step.alpha == 0.0, k
        with pytest.raises(ValueError):
            trust_region_step(-1e-3 * k * k, 0.0, 1.0, -1.0, 0.01, q_ref=k * k)
