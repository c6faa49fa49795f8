"""
Maximum Mean Discrepancy (MMD) with Gaussian kernels, computed in bounded memory.

In "Reinforcement Learning from Imperfect Demonstrations under Soft Expert Guidance" (Jing et al., AAAI 2020) the
expert guidance is a soft constraint on the discrepancy between the occupancy measure of the agent and that of the
demonstrations; MMD is used as that discrepancy. ``mmd2`` estimates the squared MMD from two samples (the unbiased
U-statistic and the biased V-statistic of Gretton et al., "A Kernel Two-Sample Test", JMLR 2012) and ``witness`` is
the witness function, whose double is the first variation of the (biased) MMD^2 with respect to the agent's
distribution, i.e. the quantity that enters the policy update as a per-sample cost.

Kernel matrices are never materialised: all sums are taken over blocks of at most ``chunk_size x chunk_size`` entries
(row sums within a block in the input dtype) and accumulated across blocks in float64, so memory is
O(chunk_size^2 + (n + m) d) whatever n * m. Gradients flow through ``mmd2`` and ``witness`` by custom autograd functions that
recompute the kernel blocks in the backward pass, so differentiating does not store the kernel matrix either.
"""

import math
from collections.abc import Sequence

import torch
from torch import Tensor

BandwidthType = float | Sequence[float] | Tensor

__all__ = ["BandwidthType", "ReweightedMMD2", "mean_kernel", "median_bandwidth", "mmd2", "witness"]


def _as_bandwidths(bandwidth: BandwidthType) -> tuple[float, ...]:
    """Normalise ``bandwidth`` to a non-empty tuple of positive finite floats."""
    if isinstance(bandwidth, Tensor):
        values = [float(v) for v in bandwidth.detach().flatten().tolist()]
    elif isinstance(bandwidth, Sequence):
        values = [float(v) for v in bandwidth]
    else:
        values = [float(bandwidth)]
    if len(values) == 0:
        raise ValueError("bandwidth must be a positive float or a non-empty sequence of positive floats")
    for sigma in values:
        if not (math.isfinite(sigma) and sigma > 0.0):
            raise ValueError(f"every bandwidth must be a positive finite float, got {sigma}")
    return tuple(values)


def _check_chunk_size(chunk_size: int) -> int:
    if int(chunk_size) != chunk_size or chunk_size < 1:
        raise ValueError(f"chunk_size must be a positive integer, got {chunk_size}")
    return int(chunk_size)


def _check_sample(t: Tensor, name: str) -> Tensor:
    """Check that ``t`` is a non-empty (n, d) sample and make it floating point."""
    if not isinstance(t, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(t).__name__}")
    if t.dim() != 2:
        raise ValueError(f"{name} must be a 2-D tensor of shape (n_samples, n_features), got shape {tuple(t.shape)}")
    if t.shape[0] == 0:
        raise ValueError(f"{name} is empty (0 samples)")
    if t.shape[1] == 0:
        raise ValueError(f"{name} has 0 features")
    if not t.is_floating_point():
        t = t.to(torch.get_default_dtype())
    return t


def _check_pair(x: Tensor, y: Tensor, x_name: str = "x", y_name: str = "y") -> tuple[Tensor, Tensor]:
    """Validate two samples and cast them to a common floating dtype."""
    x = _check_sample(x, x_name)
    y = _check_sample(y, y_name)
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"feature dimensions differ: {x_name} has {x.shape[1]} features, {y_name} has {y.shape[1]}")
    dtype = torch.promote_types(x.dtype, y.dtype)
    return x.to(dtype), y.to(dtype)


class _GaussianBlocks:
    """
    Evaluates blocks of the Gaussian kernel matrix between two point sets into reusable buffers.

    Reusing at most three ``chunk_size x chunk_size`` buffers (instead of allocating fresh tensors for every block,
    which costs page faults each time) and getting the squared distances from a single matmul of augmented
    coordinates make the block loop several times faster on CPU.
    """

    def __init__(self, a: Tensor, b: Tensor, sigmas: tuple[float, ...], chunk_size: int) -> None:
        # the kernel is translation invariant: centring shrinks |a|^2 and |b|^2, hence the cancellation error of
        # |a|^2 + |b|^2 - 2 a.b (which matters in float32 for data far from the origin)
        shift = b.mean(0)
        self.a = a - shift
        self.b = self.a if a is b else b - shift
        self.sigmas = sigmas
        self.scales = [-0.5 / s**2 for s in sigmas]
        ones_a = torch.ones(a.shape[0], 1, dtype=a.dtype, device=a.device)
        ones_b = torch.ones(b.shape[0], 1, dtype=b.dtype, device=b.device)
        # [a, |a|^2, 1] . [-2 b, 1, |b|^2] = |a - b|^2
        self.a_aug = torch.cat([self.a, (self.a * self.a).sum(1, keepdim=True), ones_a], dim=1)
        self.b_aug = torch.cat([-2.0 * self.b, ones_b, (self.b * self.b).sum(1, keepdim=True)], dim=1)
        if len(sigmas) == 1:
            # fold the exponent scale into the matmul, saving one pass over each block
            self.b_aug.mul_(self.scales[0])
        self._buffer_size = min(chunk_size, a.shape[0]) * min(chunk_size, b.shape[0])
        self._buffers: list[Tensor] = []

    def _view(self, k: int, rows: int, cols: int) -> Tensor:
        """Buffer ``k`` (allocated on first use) viewed as a contiguous (rows, cols) block."""
        while len(self._buffers) <= k:
            self._buffers.append(self.a.new_empty(self._buffer_size))
        return self._buffers[k][: rows * cols].view(rows, cols)

    def _exponents(self, rows: slice, cols: slice, zero_diagonal: bool) -> Tensor:
        """Buffer 0 <- |a_i - b_j|^2 (times -1 / (2 sigma^2) with a single bandwidth), clamped to the valid sign."""
        a_aug, b_aug = self.a_aug[rows], self.b_aug[cols]
        out = torch.mm(a_aug, b_aug.T, out=self._view(0, a_aug.shape[0], b_aug.shape[0]))
        if len(self.sigmas) == 1:
            out.clamp_max_(0.0)
        else:
            out.clamp_min_(0.0)
        if zero_diagonal:
            # a diagonal block of a set against itself: make k(u, u) = 1 exact, not up to rounding noise
            out.fill_diagonal_(0.0)
        return out

    def row_sums(self, rows: slice, cols: slice, zero_diagonal: bool = False) -> Tensor:
        """Float64 row sums of the block sum_s k_s(a_i, b_j)."""
        exponents = self._exponents(rows, cols, zero_diagonal)
        if len(self.sigmas) == 1:
            # float32 row sums of at most chunk_size terms are accurate; summing the rows in float64 is cheap
            return exponents.exp_().sum(1).to(torch.float64)
        total = torch.zeros(exponents.shape[0], dtype=torch.float64, device=exponents.device)
        tmp = self._view(1, *exponents.shape)
        for scale in self.scales:
            total += torch.mul(exponents, scale, out=tmp).exp_().sum(1)
        return total

    def matvec(self, rows: slice, cols: slice, vector: Tensor) -> Tensor:
        """Float64 product of the block sum_s k_s(a_i, b_j) with ``vector[cols]`` (float64)."""
        exponents = self._exponents(rows, cols, zero_diagonal=False)
        if len(self.sigmas) == 1:
            return exponents.exp_().to(torch.float64) @ vector[cols]
        total = torch.zeros(exponents.shape[0], dtype=torch.float64, device=exponents.device)
        tmp = self._view(1, *exponents.shape)
        for scale in self.scales:
            total += torch.mul(exponents, scale, out=tmp).exp_().to(torch.float64) @ vector[cols]
        return total

    def gradient_weights(self, rows: slice, cols: slice) -> Tensor:
        """The block W_ij = sum_s k_s(a_i, b_j) / sigma_s^2 (valid until the next call)."""
        exponents = self._exponents(rows, cols, zero_diagonal=False)
        if len(self.sigmas) == 1:
            return exponents.exp_().mul_(1.0 / self.sigmas[0] ** 2)
        weights = self._view(1, *exponents.shape).zero_()
        tmp = self._view(2, *exponents.shape)
        for sigma, scale in zip(self.sigmas, self.scales, strict=True):
            weights.add_(torch.mul(exponents, scale, out=tmp).exp_(), alpha=1.0 / sigma**2)
        return weights


class _KernelRowSums(torch.autograd.Function):
    """r_i = sum_j k(a_i, b_j), in float64, computed block-wise; the backward recomputes the blocks."""

    @staticmethod
    def forward(ctx, a: Tensor, b: Tensor, sigmas: tuple[float, ...], chunk_size: int) -> Tensor:  # type: ignore[override]
        blocks = _GaussianBlocks(a, b, sigmas, chunk_size)
        rows = torch.zeros(a.shape[0], dtype=torch.float64, device=a.device)
        for i in range(0, a.shape[0], chunk_size):
            block_rows = slice(i, i + chunk_size)
            for j in range(0, b.shape[0], chunk_size):
                rows[block_rows] += blocks.row_sums(block_rows, slice(j, j + chunk_size))
        ctx.save_for_backward(a, b)
        ctx.sigmas = sigmas
        ctx.chunk_size = chunk_size
        return rows

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_rows: Tensor) -> tuple[Tensor | None, Tensor | None, None, None]:  # type: ignore[override]
        a, b = ctx.saved_tensors
        need_a, need_b = ctx.needs_input_grad[0], ctx.needs_input_grad[1]
        if not (need_a or need_b):
            return None, None, None, None
        chunk_size = ctx.chunk_size
        blocks = _GaussianBlocks(a, b, ctx.sigmas, chunk_size)
        a_c, b_c = blocks.a, blocks.b
        g = grad_rows.to(a.dtype)
        # d k(a_i, b_j) / d a_i = k(a_i, b_j) (b_j - a_i) / sigma^2; with G_ij = g_i sum_s k_s(a_i, b_j) / sigma_s^2:
        # grad a_i = (G b)_i - (G 1)_i a_i and grad b_j = (G^T a)_j - (G^T 1)_j b_j (any common shift of a, b cancels)
        gb = torch.zeros(a.shape, dtype=torch.float64, device=a.device) if need_a else None
        g_row = torch.zeros(a.shape[0], dtype=torch.float64, device=a.device) if need_a else None
        ga = torch.zeros(b.shape, dtype=torch.float64, device=b.device) if need_b else None
        g_col = torch.zeros(b.shape[0], dtype=torch.float64, device=b.device) if need_b else None
        for i in range(0, a.shape[0], chunk_size):
            block_rows = slice(i, i + chunk_size)
            for j in range(0, b.shape[0], chunk_size):
                block_cols = slice(j, j + chunk_size)
                block = blocks.gradient_weights(block_rows, block_cols).mul_(g[block_rows, None])
                if need_a:
                    gb[block_rows] += block @ b_c[block_cols]
                    g_row[block_rows] += block.sum(1)
                if need_b:
                    ga[block_cols] += block.T @ a_c[block_rows]
                    g_col[block_cols] += block.sum(0)
        grad_a = (gb - g_row[:, None] * a_c).to(a.dtype) if need_a else None
        grad_b = (ga - g_col[:, None] * b_c).to(b.dtype) if need_b else None
        return grad_a, grad_b, None, None


class _KernelSelfSum(torch.autograd.Function):
    """S = sum_{i, l} k(a_i, a_l) (diagonal included), in float64, visiting only the blocks on and above the diagonal."""

    @staticmethod
    def forward(ctx, a: Tensor, sigmas: tuple[float, ...], chunk_size: int) -> Tensor:  # type: ignore[override]
        blocks = _GaussianBlocks(a, a, sigmas, chunk_size)
        total = torch.zeros((), dtype=torch.float64, device=a.device)
        n = a.shape[0]
        for i in range(0, n, chunk_size):
            for j in range(i, n, chunk_size):
                block_sum = blocks.row_sums(slice(i, i + chunk_size), slice(j, j + chunk_size), zero_diagonal=i == j).sum()
                # the kernel matrix is symmetric: an off-diagonal block stands for itself and its transpose
                total += block_sum if i == j else 2.0 * block_sum
        ctx.save_for_backward(a)
        ctx.sigmas = sigmas
        ctx.chunk_size = chunk_size
        return total

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_total: Tensor) -> tuple[Tensor | None, None, None]:  # type: ignore[override]
        (a,) = ctx.saved_tensors
        if not ctx.needs_input_grad[0]:
            return None, None, None
        chunk_size = ctx.chunk_size
        blocks = _GaussianBlocks(a, a, ctx.sigmas, chunk_size)
        a_c = blocks.a
        n = a.shape[0]
        # grad a_i = 2 g sum_l W_il (a_l - a_i) with W = sum_s k_s / sigma_s^2 (symmetric): accumulate W a and W 1
        wa = torch.zeros(a.shape, dtype=torch.float64, device=a.device)
        w_row = torch.zeros(n, dtype=torch.float64, device=a.device)
        for i in range(0, n, chunk_size):
            rows = slice(i, i + chunk_size)
            for j in range(i, n, chunk_size):
                cols = slice(j, j + chunk_size)
                block = blocks.gradient_weights(rows, cols)
                if i == j:
                    # the diagonal terms contribute W_ii (a_i - a_i) = 0: drop them rather than cancel them
                    block.fill_diagonal_(0.0)
                wa[rows] += block @ a_c[cols]
                w_row[rows] += block.sum(1)
                if i != j:
                    wa[cols] += block.T @ a_c[rows]
                    w_row[cols] += block.sum(0)
        grad_a = (2.0 * grad_total) * (wa - w_row[:, None] * a_c)
        return grad_a.to(a.dtype), None, None


def _kernel_block_sum(a: Tensor, b: Tensor, bandwidth: BandwidthType, chunk_size: int = 4096) -> Tensor:
    """
    Sum of k(a_i, b_j) over all pairs, as a 0-dim float64 tensor, without forming the kernel matrix.

    Passing the same tensor as ``a`` and ``b`` uses the symmetric algorithm (half the kernel evaluations).
    """
    sigmas = _as_bandwidths(bandwidth)
    chunk_size = _check_chunk_size(chunk_size)
    if a is b:
        return _KernelSelfSum.apply(a, sigmas, chunk_size)
    return _KernelRowSums.apply(a, b, sigmas, chunk_size).sum()


def median_bandwidth(
    x: Tensor,
    y: Tensor | None = None,
    max_samples: int = 1000,
    generator: torch.Generator | None = None,
) -> float:
    """
    Median heuristic for the Gaussian kernel bandwidth.

    Returns the median of the Euclidean distances between distinct pairs of points of the pooled sample ``[x; y]``
    (of ``x`` alone when ``y`` is None).
    When the pool has more than ``max_samples`` points, a uniform random subset of ``max_samples`` of them is used,
    so the cost is at most O(max_samples^2 * d).

    :param x: first sample, shape (n, d)
    :param y: second sample, shape (m, d), or None
    :param max_samples: maximum number of pooled points used (at least 2)
    :param generator: random generator for the subsampling (for reproducibility)
    :return: the bandwidth, a positive float. If the median distance is 0 (e.g. many repeated points), the mean of
        the non-zero distances is returned instead, and 1.0 if all points coincide.
    """
    if max_samples < 2:
        raise ValueError(f"max_samples must be at least 2, got {max_samples}")
    if y is None:
        pool = _check_sample(x, "x").detach().to(torch.float64)
    else:
        x, y = _check_pair(x, y)
        pool = torch.cat([x.detach(), y.detach()]).to(torch.float64)
    if pool.shape[0] < 2:
        raise ValueError(f"the median heuristic needs at least 2 points, got {pool.shape[0]}")
    if pool.shape[0] > max_samples:
        device = generator.device if generator is not None else pool.device
        index = torch.randperm(pool.shape[0], generator=generator, device=device)[:max_samples]
        pool = pool[index.to(pool.device)]
    dists = torch.sort(torch.nn.functional.pdist(pool)).values
    n_pairs = dists.numel()
    # average of the two middle values for an even count (same convention as numpy.median)
    median = 0.5 * float(dists[(n_pairs - 1) // 2] + dists[n_pairs // 2])
    if median > 0.0:
        return median
    nonzero = dists[dists > 0]
    if nonzero.numel() > 0:
        return float(nonzero.mean())
    return 1.0


def mmd2(
    x: Tensor,
    y: Tensor,
    bandwidth: BandwidthType,
    unbiased: bool = True,
    chunk_size: int = 4096,
) -> Tensor:
    """
    Squared MMD between the samples ``x`` and ``y`` with a Gaussian kernel ``k(u, v) = exp(-|u - v|^2 / (2 sigma^2))``.

    The unbiased estimator (U-statistic) is
    mean_{i != j} k(x_i, x_j) + mean_{i != j} k(y_i, y_j) - 2 mean_{i, j} k(x_i, y_j)
    and can be negative; the biased one (V-statistic) includes the diagonal terms and is non-negative.

    Memory: the kernel is evaluated block by block into reused ``chunk_size x chunk_size`` buffers of the input dtype
    (one for a single bandwidth, up to three for a sequence of them: the sum and its terms), beside O((n + m) d)
    shifted copies of the samples and float64 accumulators; the kernel matrix is never stored, neither forward nor
    backward. Bound: for n = 16,000 and m = 100,000 points, d = 20, float32, one bandwidth and the default
    chunk_size = 4096, the forward pass, the backward pass with respect to ``x`` and :func:`witness` at the n points
    together raise the process's peak memory by less than 150 MiB (``tests/test_mmd.py::test_memory_is_bounded``;
    a 16,000 x 100,000 float32 kernel matrix alone would take 6.1 GiB). Each chunk_size^2 buffer is 64 MiB at the
    default, so three bandwidths need more than the bound, and ``chunk_size=8192`` quadruples each buffer.

    :param x: first sample (e.g. the agent's), shape (n, d)
    :param y: second sample (e.g. the demonstrations), shape (m, d)
    :param bandwidth: kernel width sigma, or a sequence of widths: the kernel is then the sum of the Gaussian kernels
    :param unbiased: whether to use the unbiased estimator (requires n >= 2 and m >= 2)
    :param chunk_size: kernel blocks have at most ``chunk_size x chunk_size`` entries, bounding the memory used
    :return: 0-dim float64 tensor, differentiable with respect to ``x`` and ``y``
    """
    x, y = _check_pair(x, y)
    sigmas = _as_bandwidths(bandwidth)
    chunk_size = _check_chunk_size(chunk_size)
    n, m = x.shape[0], y.shape[0]
    if unbiased and (n < 2 or m < 2):
        raise ValueError(f"the unbiased MMD^2 estimator needs at least 2 samples in each set, got n={n} and m={m}")

    k_xx = _kernel_block_sum(x, x, sigmas, chunk_size)
    k_yy = _kernel_block_sum(y, y, sigmas, chunk_size)
    k_xy = _kernel_block_sum(x, y, sigmas, chunk_size)
    if unbiased:
        # each diagonal term is k(u, u) = 1 per bandwidth and is exactly that in the block sums
        n_kernels = len(sigmas)
        term_xx = (k_xx - n * n_kernels) / (n * (n - 1))
        term_yy = (k_yy - m * n_kernels) / (m * (m - 1))
    else:
        term_xx = k_xx / n**2
        term_yy = k_yy / m**2
    return term_xx + term_yy - 2.0 * k_xy / (n * m)


def mean_kernel(x: Tensor, bandwidth: BandwidthType, chunk_size: int = 4096) -> float:
    """
    Mean kernel value over the distinct pairs of ``x``: ``sum_{i != j} k(x_i, x_j) / (n (n - 1))``.

    This is the self-similarity term of the unbiased MMD^2 estimator; for a sequence of bandwidths the kernel is the
    sum of the Gaussian kernels, so the value lies in [0, number of bandwidths]. Computed block by block, like
    :func:`mmd2`.

    :param x: the sample, shape (n, d), n >= 2
    :param bandwidth: kernel width sigma, or a sequence of widths
    :param chunk_size: kernel blocks have at most ``chunk_size x chunk_size`` entries
    :return: the mean, a float
    """
    x = _check_sample(x, "x").detach()
    sigmas = _as_bandwidths(bandwidth)
    n = x.shape[0]
    if n < 2:
        raise ValueError(f"the mean kernel value over distinct pairs needs at least 2 samples, got {n}")
    total = _kernel_block_sum(x, x, sigmas, _check_chunk_size(chunk_size))
    # the diagonal terms are exactly k(u, u) = 1 per bandwidth in the block sums
    return float((total - n * len(sigmas)) / (n * (n - 1)))


def witness(
    points: Tensor,
    x: Tensor,
    y: Tensor,
    bandwidth: BandwidthType,
    chunk_size: int = 4096,
) -> Tensor:
    """
    Unnormalised MMD witness function f(p) = mean_j k(p, x_j) - mean_i k(p, y_i) at each row of ``points``.

    With P_w = sum_i w_i delta_{x_i}, the biased MMD^2(P_w, y) has derivative d MMD^2 / d w_i = 2 f(x_i) at uniform
    weights w_i = 1 / n, so ``2 * witness(x, x, y, ...)`` is the first variation of MMD^2 in the agent's distribution
    (positive where the agent over-visits relative to the demonstrations).

    :param points: where to evaluate the witness, shape (p, d)
    :param x: agent sample, shape (n, d)
    :param y: demonstration sample, shape (m, d)
    :param bandwidth: kernel width sigma, or a sequence of widths (sum of Gaussian kernels)
    :param chunk_size: kernel blocks have at most ``chunk_size x chunk_size`` entries
    :return: tensor of shape (p,), with the dtype of ``points``, differentiable with respect to all inputs
    """
    points = _check_sample(points, "points")
    x, y = _check_pair(x, y)
    if points.shape[1] != x.shape[1]:
        raise ValueError(f"feature dimensions differ: points have {points.shape[1]} features, x and y have {x.shape[1]}")
    sigmas = _as_bandwidths(bandwidth)
    chunk_size = _check_chunk_size(chunk_size)
    out_dtype = points.dtype
    dtype = torch.promote_types(points.dtype, x.dtype)
    points, x, y = points.to(dtype), x.to(dtype), y.to(dtype)
    mean_x = _KernelRowSums.apply(points, x, sigmas, chunk_size) / x.shape[0]
    mean_y = _KernelRowSums.apply(points, y, sigmas, chunk_size) / y.shape[0]
    return (mean_x - mean_y).to(out_dtype)


class ReweightedMMD2:
    """
    Squared MMD of a reweighted sample ``x`` against ``y``: the agent's batch as another policy would have drawn it.

    With weights w_i >= 0 (e.g. the likelihood ratios pi'(a_i | s_i) / pi(a_i | s_i) of the batch's pairs), the
    agent's distribution is sum_i w_i delta_{x_i} / sum_i w_i, and

        MMD^2_w = sum_{i != l} w_i w_l k(x_i, x_l) / (W^2 - sum_i w_i^2) + mean_{j != l} k(y_j, y_l)
                  - 2 sum_{i, j} w_i k(x_i, y_j) / (W m),      W = sum_i w_i,

    (diagonals included, and W^2 in the first denominator, for the biased estimator). At w = 1 it is :func:`mmd2`.
    The terms that do not depend on w are computed once; each call costs one pass over the n x n kernel blocks.
    Unbiased, with (almost) all the weight on one pair, it is inf.

    :param x: the agent's sample, shape (n, d), n >= 2
    :param y: the demonstrations, shape (m, d), m >= 2
    :param bandwidth: kernel width sigma, or a sequence of widths (sum of Gaussian kernels)
    :param unbiased: the unbiased (U-statistic) form, as :func:`mmd2`
    :param chunk_size: kernel blocks have at most ``chunk_size x chunk_size`` entries
    """

    def __init__(self, x: Tensor, y: Tensor, bandwidth: BandwidthType, unbiased: bool = True, chunk_size: int = 4096) -> None:
        x, y = _check_pair(x.detach(), y.detach())
        self.sigmas = _as_bandwidths(bandwidth)
        self.chunk_size = _check_chunk_size(chunk_size)
        self.unbiased = unbiased
        self.n, m = x.shape[0], y.shape[0]
        if self.n < 2 or m < 2:
            raise ValueError(f"MMD^2 needs at least 2 samples in each set, got n={self.n} and m={m}")
        self._blocks = _GaussianBlocks(x, x, self.sigmas, self.chunk_size)
        k_yy = _kernel_block_sum(y, y, self.sigmas, self.chunk_size)
        n_kernels = len(self.sigmas)
        self._term_yy = float((k_yy - m * n_kernels) / (m * (m - 1)) if unbiased else k_yy / m**2)
        # row sums of k(x_i, y_j) over j, divided by m: the demo half of the witness at each x_i
        self._cross = _KernelRowSums.apply(x, y, self.sigmas, self.chunk_size) / m

    def __call__(self, weights: Tensor) -> float:
        """MMD^2 of ``x`` weighted by ``weights`` (shape (n,), non-negative, not all zero) against ``y``."""
        w = weights.detach().reshape(-1).to(torch.float64)
        if w.shape[0] != self.n:
            raise ValueError(f"weights has {w.shape[0]} entries, the sample {self.n}")
        if not bool(torch.all(w >= 0)) or not float(w.sum()) > 0:
            raise ValueError("weights must be non-negative and not all zero")
        total = float(w.sum())
        kw = torch.zeros_like(w)
        for i in range(0, self.n, self.chunk_size):
            rows = slice(i, i + self.chunk_size)
            for j in range(0, self.n, self.chunk_size):
                kw[rows] += self._blocks.matvec(rows, slice(j, j + self.chunk_size), w)
        quadratic = float(w @ kw)
        if self.unbiased:
            square = float(w @ w)
            if not total**2 - square > 1e-12 * total**2:  # (almost) all the weight on one pair: no pair to compare
                return float("inf")
            # k(u, u) = 1 per bandwidth on the diagonal
            term_xx = (quadratic - square * len(self.sigmas)) / (total**2 - square)
        else:
            term_xx = quadratic / total**2
        return term_xx + self._term_yy - 2.0 * float(w @ self._cross) / total
