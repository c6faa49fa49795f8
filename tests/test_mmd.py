"""
Tests for sb3_softconstraint.common.mmd, checked against independent brute-force computations (explicit loops over
pairs in numpy float64, scipy distances, finite differences), never against the module's own output.
"""

import inspect
import math
import re
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from scipy.spatial.distance import pdist

from sb3_softconstraint.common.mmd import median_bandwidth, mmd2, witness

SINGLE = 1.3
MULTI = [0.4, 1.1, 3.0]


def brute_kernel(u: np.ndarray, v: np.ndarray, bandwidth) -> float:
    sigmas = [bandwidth] if np.isscalar(bandwidth) else list(bandwidth)
    sq = float(np.sum((u - v) ** 2))
    return sum(math.exp(-sq / (2.0 * s**2)) for s in sigmas)


def brute_mmd2(x: np.ndarray, y: np.ndarray, bandwidth, unbiased: bool) -> float:
    n, m = len(x), len(y)
    k_xx = k_yy = k_xy = 0.0
    for i in range(n):
        for j in range(n):
            if not (unbiased and i == j):
                k_xx += brute_kernel(x[i], x[j], bandwidth)
    for i in range(m):
        for j in range(m):
            if not (unbiased and i == j):
                k_yy += brute_kernel(y[i], y[j], bandwidth)
    for i in range(n):
        for j in range(m):
            k_xy += brute_kernel(x[i], y[j], bandwidth)
    if unbiased:
        return k_xx / (n * (n - 1)) + k_yy / (m * (m - 1)) - 2.0 * k_xy / (n * m)
    return k_xx / n**2 + k_yy / m**2 - 2.0 * k_xy / (n * m)


def brute_witness(points: np.ndarray, x: np.ndarray, y: np.ndarray, bandwidth) -> np.ndarray:
    out = np.zeros(len(points))
    for p in range(len(points)):
        out[p] = np.mean([brute_kernel(points[p], xi, bandwidth) for xi in x]) - np.mean(
            [brute_kernel(points[p], yi, bandwidth) for yi in y]
        )
    return out


def brute_weighted_mmd2(w: np.ndarray, x: np.ndarray, y: np.ndarray, bandwidth) -> float:
    """Biased MMD^2 between sum_i w_i delta_{x_i} (weights not renormalised) and the uniform distribution on y."""
    n, m = len(x), len(y)
    k_xx = np.array([[brute_kernel(x[i], x[j], bandwidth) for j in range(n)] for i in range(n)])
    k_xy = np.array([[brute_kernel(x[i], y[j], bandwidth) for j in range(m)] for i in range(n)])
    k_yy = np.array([[brute_kernel(y[i], y[j], bandwidth) for j in range(m)] for i in range(m)])
    return float(w @ k_xx @ w - 2.0 * w @ k_xy.mean(axis=1) + k_yy.mean())


def sample(rng: np.random.Generator, n: int, d: int = 3, shift: float = 0.0) -> np.ndarray:
    return rng.normal(size=(n, d)) + shift


@pytest.mark.parametrize("unbiased", [True, False])
@pytest.mark.parametrize("bandwidth", [SINGLE, MULTI])
@pytest.mark.parametrize("n, m", [(7, 11), (30, 13), (2, 2)])
def test_mmd2_matches_brute_force(n: int, m: int, bandwidth, unbiased: bool) -> None:
    rng = np.random.default_rng(n * 100 + m)
    x, y = sample(rng, n), sample(rng, m, shift=0.5)
    expected = brute_mmd2(x, y, bandwidth, unbiased)
    value = mmd2(torch.from_numpy(x), torch.from_numpy(y), bandwidth, unbiased=unbiased)
    assert value.dtype == torch.float64 and value.dim() == 0
    assert value.item() == pytest.approx(expected, rel=1e-10, abs=1e-14)


@pytest.mark.parametrize("unbiased", [True, False])
@pytest.mark.parametrize("bandwidth", [SINGLE, MULTI])
def test_chunking_does_not_change_result(bandwidth, unbiased: bool) -> None:
    rng = np.random.default_rng(1)
    # n and m are not multiples of the small chunk sizes, so ragged edge blocks are exercised
    x, y = sample(rng, 17), sample(rng, 10, shift=0.3)
    expected = brute_mmd2(x, y, bandwidth, unbiased)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    for chunk_size in (1, 3, 4, 10**6):
        value = mmd2(xt, yt, bandwidth, unbiased=unbiased, chunk_size=chunk_size).item()
        assert value == pytest.approx(expected, rel=1e-10, abs=1e-14), chunk_size


def test_mmd2_float32_input() -> None:
    rng = np.random.default_rng(2)
    x, y = sample(rng, 20), sample(rng, 15, shift=1.0)
    expected = brute_mmd2(x, y, MULTI, True)
    value = mmd2(torch.from_numpy(x).float(), torch.from_numpy(y).float(), MULTI, chunk_size=6)
    assert value.dtype == torch.float64
    assert value.item() == pytest.approx(expected, rel=1e-4)


@pytest.mark.parametrize("unbiased", [True, False])
def test_mmd2_float32_far_from_origin(unbiased: bool) -> None:
    # |x|^2 + |y|^2 - 2 x.y cancels badly in float32 for data far from the origin unless the data are centred first
    rng = np.random.default_rng(11)
    x = (sample(rng, 20) + 300.0).astype(np.float32)
    y = (sample(rng, 25) + 300.3).astype(np.float32)
    expected = brute_mmd2(x.astype(np.float64), y.astype(np.float64), 1.0, unbiased)
    value = mmd2(torch.from_numpy(x), torch.from_numpy(y), 1.0, unbiased=unbiased, chunk_size=8)
    assert value.item() == pytest.approx(expected, rel=1e-5)


def test_mmd2_identical_samples_biased_is_zero() -> None:
    x = torch.from_numpy(sample(np.random.default_rng(3), 12))
    assert mmd2(x, x.clone(), SINGLE, unbiased=False, chunk_size=5).item() == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("bandwidth", [SINGLE, MULTI])
@pytest.mark.parametrize("chunk_size", [2, 4096])
def test_witness_matches_brute_force(bandwidth, chunk_size: int) -> None:
    rng = np.random.default_rng(4)
    x, y, points = sample(rng, 9), sample(rng, 14, shift=0.7), sample(rng, 5, shift=0.2)
    expected = brute_witness(points, x, y, bandwidth)
    value = witness(torch.from_numpy(points), torch.from_numpy(x), torch.from_numpy(y), bandwidth, chunk_size=chunk_size)
    assert value.shape == (5,) and value.dtype == torch.float64
    np.testing.assert_allclose(value.numpy(), expected, rtol=1e-10, atol=1e-14)
    value32 = witness(torch.from_numpy(points).float(), torch.from_numpy(x), torch.from_numpy(y), bandwidth)
    assert value32.dtype == torch.float32


@pytest.mark.parametrize("bandwidth", [SINGLE, MULTI])
def test_witness_is_first_variation_of_mmd2(bandwidth) -> None:
    rng = np.random.default_rng(5)
    n = 8
    x, y = sample(rng, n), sample(rng, 11, shift=0.8)
    wit = witness(torch.from_numpy(x), torch.from_numpy(x), torch.from_numpy(y), bandwidth, chunk_size=3).numpy()
    w0 = np.full(n, 1.0 / n)
    eps = 1e-4
    # sanity: at uniform weights the weighted MMD^2 is the biased estimator
    assert brute_weighted_mmd2(w0, x, y, bandwidth) == pytest.approx(brute_mmd2(x, y, bandwidth, False), rel=1e-12)
    for i in range(n):
        e = np.zeros(n)
        e[i] = eps
        derivative = (brute_weighted_mmd2(w0 + e, x, y, bandwidth) - brute_weighted_mmd2(w0 - e, x, y, bandwidth)) / (2 * eps)
        assert derivative == pytest.approx(2.0 * wit[i], abs=1e-6)


@pytest.mark.parametrize("n, m", [(4, 6), (5, 4), (30, 21)])  # 45 (odd) / 36 (even) / 1275 (odd) pairs
def test_median_bandwidth_matches_scipy(n: int, m: int) -> None:
    rng = np.random.default_rng(n + m)
    x, y = sample(rng, n, d=4), sample(rng, m, d=4, shift=2.0)
    expected = float(np.median(pdist(np.concatenate([x, y]))))
    value = median_bandwidth(torch.from_numpy(x), torch.from_numpy(y))
    assert isinstance(value, float)
    assert value == pytest.approx(expected, rel=1e-12)
    assert median_bandwidth(torch.from_numpy(x).float(), torch.from_numpy(y).float()) == pytest.approx(expected, rel=1e-5)


def test_median_bandwidth_subsampling() -> None:
    rng = np.random.default_rng(6)
    x, y = sample(rng, 600), sample(rng, 500, shift=1.0)
    xt, yt = torch.from_numpy(x), torch.from_numpy(y)
    full = float(np.median(pdist(np.concatenate([x, y]))))
    values = [median_bandwidth(xt, yt, max_samples=200, generator=torch.Generator().manual_seed(s)) for s in range(3)]
    # reproducible with the same seed, random across seeds, close to the full-pool median
    assert values[0] == median_bandwidth(xt, yt, max_samples=200, generator=torch.Generator().manual_seed(0))
    assert len(set(values)) > 1
    for value in values:
        assert value == pytest.approx(full, rel=0.1)
        assert value != pytest.approx(full, rel=1e-9)


def test_median_bandwidth_degenerate() -> None:
    same = torch.ones(6, 3)
    value = median_bandwidth(same, same.clone())
    assert math.isfinite(value) and value > 0
    # 12 identical points and 2 distinct ones: most pairwise distances are 0, so the median is 0
    rng = np.random.default_rng(7)
    x = np.concatenate([np.zeros((12, 3)), sample(rng, 1)])
    y = sample(rng, 1, shift=3.0)
    dists = pdist(np.concatenate([x, y]))
    assert np.median(dists) == 0.0
    value = median_bandwidth(torch.from_numpy(x), torch.from_numpy(y))
    assert value == pytest.approx(float(dists[dists > 0].mean()), rel=1e-12)


def test_mmd2_statistics() -> None:
    gen = torch.Generator().manual_seed(8)
    repeats, n, d = 40, 40, 2
    null_unbiased, null_biased, alt_unbiased = [], [], []
    for _ in range(repeats):
        x, y, z = (torch.randn(n, d, generator=gen, dtype=torch.float64) for _ in range(3))
        null_unbiased.append(mmd2(x, y, 1.0).item())
        null_biased.append(mmd2(x, y, 1.0, unbiased=False).item())
        alt_unbiased.append(mmd2(x, z + 1.5, 1.0).item())
    null_unbiased = np.array(null_unbiased)
    null_std = null_unbiased.std(ddof=1)
    # unbiased: centred on 0 (within 3 standard errors) and takes both signs; biased: always positive
    assert abs(null_unbiased.mean()) < 3.0 * null_std / math.sqrt(repeats)
    assert (null_unbiased < 0).any() and (null_unbiased > 0).any()
    assert min(null_biased) > 0
    assert np.mean(null_biased) > np.mean(null_unbiased) + 3.0 * null_std / math.sqrt(repeats)
    # a shifted distribution is far outside the null spread
    assert min(alt_unbiased) > null_unbiased.mean() + 10.0 * null_std


@pytest.mark.parametrize("unbiased", [True, False])
@pytest.mark.parametrize("bandwidth", [SINGLE, MULTI])
def test_mmd2_gradient_matches_finite_differences(bandwidth, unbiased: bool) -> None:
    rng = np.random.default_rng(9)
    x_np, y_np = sample(rng, 5), sample(rng, 4, shift=0.6)
    x = torch.from_numpy(x_np).requires_grad_(True)
    y = torch.from_numpy(y_np).requires_grad_(True)
    grad_x, grad_y = torch.autograd.grad(mmd2(x, y, bandwidth, unbiased=unbiased, chunk_size=2), (x, y))
    eps = 1e-6
    for arr, grad in ((x_np, grad_x), (y_np, grad_y)):
        numeric = np.zeros_like(arr)
        for idx in np.ndindex(arr.shape):
            orig = arr[idx]
            arr[idx] = orig + eps
            plus = brute_mmd2(x_np, y_np, bandwidth, unbiased)
            arr[idx] = orig - eps
            minus = brute_mmd2(x_np, y_np, bandwidth, unbiased)
            arr[idx] = orig
            numeric[idx] = (plus - minus) / (2 * eps)
        np.testing.assert_allclose(grad.numpy(), numeric, rtol=1e-6, atol=1e-9)


def test_gradcheck_witness_and_float32_grad() -> None:
    gen = torch.Generator().manual_seed(10)
    points = torch.randn(3, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    x = torch.randn(5, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    y = torch.randn(3, 2, generator=gen, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda p, a, b: witness(p, a, b, MULTI, chunk_size=2), (points, x, y))
    # the agent sample used as evaluation points too (same tensor passed twice)
    assert torch.autograd.gradcheck(lambda a, b: witness(a, a, b, SINGLE, chunk_size=2), (x, y))
    x32 = x.detach().float().requires_grad_(True)
    mmd2(x32, y.detach(), SINGLE).backward()
    (grad64,) = torch.autograd.grad(mmd2(x, y.detach(), SINGLE), (x,))
    assert x32.grad is not None and x32.grad.dtype == torch.float32
    torch.testing.assert_close(x32.grad.double(), grad64, rtol=1e-4, atol=1e-6)


def test_errors() -> None:
    x, y = torch.randn(5, 3), torch.randn(6, 3)
    with pytest.raises(ValueError, match="feature dimensions differ"):
        mmd2(x, torch.randn(6, 4), 1.0)
    with pytest.raises(ValueError, match="feature dimensions differ"):
        witness(torch.randn(2, 4), x, y, 1.0)
    with pytest.raises(ValueError, match="feature dimensions differ"):
        median_bandwidth(x, torch.randn(6, 4))
    with pytest.raises(ValueError, match="empty"):
        mmd2(torch.empty(0, 3), y, 1.0, unbiased=False)
    with pytest.raises(ValueError, match="empty"):
        mmd2(x, torch.empty(0, 3), 1.0)
    with pytest.raises(ValueError, match="empty"):
        witness(torch.empty(0, 3), x, y, 1.0)
    with pytest.raises(ValueError, match="at least 2 samples"):
        mmd2(x[:1], y, 1.0)
    with pytest.raises(ValueError, match="at least 2 samples"):
        mmd2(x, y[:1], 1.0, unbiased=True)
    assert torch.isfinite(mmd2(x[:1], y[:1], 1.0, unbiased=False))  # the biased estimator is defined for n = m = 1
    with pytest.raises(ValueError, match="2-D"):
        mmd2(torch.randn(5), y, 1.0)
    with pytest.raises(ValueError, match="bandwidth"):
        mmd2(x, y, -1.0)
    with pytest.raises(ValueError, match="bandwidth"):
        mmd2(x, y, [])
    with pytest.raises(ValueError, match="chunk_size"):
        mmd2(x, y, 1.0, chunk_size=0)


_MEMORY_SCRIPT = textwrap.dedent(
    """
    import resource, sys, torch
    from sb3_softconstraint.common.mmd import mmd2, witness
    n, m, d, chunk = (int(v) for v in sys.argv[1:5])
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(n, d, generator=gen).requires_grad_(True)
    y = torch.randn(m, d, generator=gen) + 0.1
    # warm up torch's lazy allocations before the baseline
    mmd2(x[:10].detach(), y[:10], 4.0).item(), witness(x[:10].detach(), x[:10].detach(), y[:10], 4.0)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    value = mmd2(x, y, 4.0, chunk_size=chunk)
    value.backward()
    cost = witness(x.detach(), x.detach(), y, 4.0, chunk_size=chunk)
    after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    assert torch.isfinite(value) and torch.isfinite(x.grad).all() and torch.isfinite(cost).all()
    print((after - before) * 1024)  # ru_maxrss is in KiB on Linux
    """
)


def documented_memory_bound() -> tuple[int, int, int, int]:
    """(n, m, d, bound in bytes) as ``mmd2``'s docstring states them."""
    doc = " ".join(mmd2.__doc__.split())
    sizes = re.search(r"for n = ([\d,]+) and m = ([\d,]+) points, d = (\d+), float32, one bandwidth and the default", doc)
    bound = re.search(r"peak memory by less than (\d+) MiB", doc)
    assert sizes and bound, "mmd2's docstring no longer states its memory bound"
    n, m, d = (int(v.replace(",", "")) for v in sizes.groups())
    return n, m, d, int(bound.group(1)) * 2**20


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="ru_maxrss units are platform specific")
def test_memory_is_bounded() -> None:
    """
    The bound in ``mmd2``'s docstring, at the sizes it names (16,000 x 100,000 points, d = 20, float32, the default
    chunk_size): forward, backward with respect to x and the witness raise the peak RSS by less than 150 MiB.

    A non-chunked implementation holds the 16,000 x 100,000 kernel matrix (6.1 GiB in float32); a chunk of 8192
    already breaks the bound (one 8192^2 float32 buffer is 256 MiB). About 50 s on one core (the 100,000^2 / 2 demo
    self-sum dominates).
    """
    n, m, d, bound = documented_memory_bound()
    chunk = inspect.signature(mmd2).parameters["chunk_size"].default
    assert (n, m, d, bound, chunk) == (16_000, 100_000, 20, 150 * 2**20, 4096)
    result = subprocess.run(
        [sys.executable, "-c", _MEMORY_SCRIPT, str(n), str(m), str(d), str(chunk)],
        capture_output=True,
        text=True,
        timeout=600,
        check=True,
    )
    peak_increase = int(result.stdout.strip().splitlines()[-1])
    assert peak_increase < bound, f"peak RSS grew by {peak_increase / 2**20:.0f} MiB"
