"""Gaussian radial basis function networks (Lemma 3 of the paper).

g(X) = W^T S(X) + eps with S(X) = [s_1(X) ... s_m(X)]^T and
s_i(X) = exp(-(X - mu_i)^T (X - mu_i) / sigma_i^2): the width enters as sigma^2, with no
factor 2 (Open point 7 of docs/paper.md).

Layout (Open point 7; the paper gives only the node counts): each network normalises its input
box [lo, hi] to [-1, 1]^d and places its m centres on a scrambled Halton sequence in that cube
(low discrepancy, so any m covers the box evenly, unlike a grid that needs m = k^d). All widths
are equal to ``width_scale`` times the mean nearest-neighbour distance of the centres, so
neighbouring Gaussians overlap and S varies smoothly. Different seeds give different centre
sets, so networks that share an input are still linearly independent functions.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numba import njit

from . import _kernels


class RbfKernel(NamedTuple):
    """A regressor as `rbf_bank` evaluates it: input indices, centre offsets, scales, block
    starts, A^T, per column the row range where it is non-zero, and b (`RBFBank`); then the
    scratch of `tiltquad._kernels.rbf_bank_into` (xa, acc, cols), so that an evaluation
    allocates nothing."""

    idx: np.ndarray
    mid: np.ndarray
    inv_half: np.ndarray
    starts: np.ndarray
    a_t: np.ndarray
    row_lo: np.ndarray
    row_hi: np.ndarray
    b: np.ndarray
    xa: np.ndarray
    acc: np.ndarray
    cols: np.ndarray


@njit(cache=True)
def rbf_bank(v, net, out):
    """The stacked Gaussian regressor of ``net`` (an `RbfKernel`) at the input vector v into
    out (`tiltquad._kernels.rbf_bank`)."""
    _kernels.rbf_bank_into(v, net.idx, net.mid, net.inv_half, net.starts, net.a_t,
                           net.row_lo, net.row_hi, net.b, out, net.xa, net.acc, net.cols)


def _first_primes(count: int) -> list[int]:
    """The first ``count`` primes (the bases of a ``count``-dimensional Halton sequence)."""
    primes: list[int] = []
    k = 2
    while len(primes) < count:
        if all(k % p for p in primes if p * p <= k):
            primes.append(k)
        k += 1
    return primes


def _owned_generator(seed: int | np.random.Generator | None) -> np.random.Generator:
    """The generator a scrambled Halton sequence draws its permutations from: a new one from
    an integer seed (or None: OS entropy), or the first child spawned from a given
    `numpy.random.Generator` (so the caller's generator is not advanced; its seed sequence
    records the spawn)."""
    if isinstance(seed, np.random.Generator):
        return seed.spawn(1)[0]
    if seed is None or (isinstance(seed, numbers.Integral) and not isinstance(seed, bool)):
        return np.random.default_rng(seed)
    raise TypeError(f"seed must be an integer >= 0 or a numpy Generator, got {seed!r}")


def _digit_permutations(base: int, rng: np.random.Generator) -> np.ndarray:
    """Random permutations of the digits 0..base-1, one per digit position that a double
    resolves (base^-k > 2^-54), shape (count, base), int64; row k scrambles digit k + 1."""
    count = math.ceil(54 / math.log2(base)) - 1
    perms = np.repeat(np.arange(base, dtype=np.int64)[None], count, axis=0)
    for row in perms:
        rng.shuffle(row)
    return perms


def _scrambled_radical_inverse(n: int, base: int, perms: np.ndarray) -> np.ndarray:
    """Points 0..n-1 of the van der Corput sequence in ``base`` with digit k of each index
    replaced by ``perms[k][digit]`` (Owen's randomised Halton), shape (n,), in [0, 1)."""
    quotient = np.arange(n, dtype=np.int64)
    out = np.zeros(n)
    scale = 1.0 / base
    for perm in perms:
        quotient, digit = np.divmod(quotient, base)
        out += perm[digit] * scale
        scale /= base
    return out


def scrambled_halton(n: int, d: int, seed: int | np.random.Generator | None = 0) -> np.ndarray:
    """The first ``n`` points of a ``d``-dimensional scrambled Halton sequence in [0, 1)^d,
    shape (n, d): dimension j is the van der Corput sequence in the j-th prime base with
    random digit permutations (Owen 2017, "A randomized Halton algorithm in R").

    ``seed`` is an integer >= 0 or a `numpy.random.Generator` (a child is spawned from it).
    The permutations are drawn in the order and from the generator that
    ``scipy.stats.qmc.Halton(d, scramble=True, seed=seed).random(n)`` uses, so the points are
    the same as scipy's."""
    rng = _owned_generator(seed)
    perms = [_digit_permutations(base, rng) for base in _first_primes(d)]
    return np.array([_scrambled_radical_inverse(n, base, p)
                     for base, p in zip(_first_primes(d), perms)]).T.reshape(n, d)


def _squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a_k - b_k|^2 for paired rows of a and b (shape (K, d) each), shape (K,), summed in the
    order of scipy's cKDTree: four running sums over the coordinates i, i + 4, i + 8, ...
    (i = 0..3) of the first d - d mod 4, added in turn, then the rest one by one."""
    diff = a - b
    sq = diff * diff
    d = sq.shape[1]
    full = d - d % 4
    lanes = [np.zeros(sq.shape[0]) for _ in range(4)]
    for k in range(full):
        lanes[k % 4] += sq[:, k]
    total = ((lanes[0] + lanes[1]) + lanes[2]) + lanes[3]
    for k in range(full, d):
        total += sq[:, k]
    return total


def nearest_neighbour_distances(points: np.ndarray) -> np.ndarray:
    """The Euclidean distance from each of ``points`` (shape (m, d), m >= 2) to its nearest
    other point, shape (m,); exact: the ones ``scipy.spatial.cKDTree(points).query(points,
    k=2)`` gives (the same sums, `_squared_distances`), without importing scipy.spatial.

    The candidates come from the Gram form |x|^2 + |y|^2 - 2 x.y (one matrix product); every
    point within a bound of its rounding error of the least is then measured exactly. O(m^2 d)
    time; blocks of rows bound the memory."""
    m, d = points.shape
    norms = np.einsum("ij,ij->i", points, points)
    # The Gram form's error is below (2 d + 8) eps (|x|^2 + |y|^2), the exact sums' below
    # (d + 1) eps |x - y|^2: keep every point within 16 times twice that of the row's least.
    eps = np.finfo(float).eps
    slack = 16 * (2 * d + 8) * eps * (norms + norms.max())
    out = np.empty(m)
    rows = max(1, (1 << 20) // m)  # a block's arrays hold 2^20 doubles (8 MB) each
    for start in range(0, m, rows):
        stop = min(start + rows, m)
        gram = norms[start:stop, None] + norms[None, :] - 2.0 * (points[start:stop] @ points.T)
        gram[np.arange(stop - start), np.arange(start, stop)] = np.inf  # not the point itself
        least = gram.min(axis=1)
        bound = least + 2 * slack[start:stop] + 32 * (d + 1) * eps * np.abs(least)
        i, j = np.nonzero(gram <= bound[:, None])
        exact = _squared_distances(points[start + i], points[j])
        best = np.full(stop - start, np.inf)
        np.minimum.at(best, i, exact)
        out[start:stop] = np.sqrt(best)
    return out


class _Compiled:
    """The compiled evaluation's arrays, shared by `RBFNetwork` and `RBFBank`."""

    _idx: np.ndarray
    _mid: np.ndarray
    _inv_half: np.ndarray
    _starts: np.ndarray
    _a_t: np.ndarray
    _row_lo: np.ndarray
    _row_hi: np.ndarray
    _b: np.ndarray

    @property
    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """The arrays `tiltquad._kernels.rbf_bank` evaluates this regressor from, in its
        argument order (input indices, centre offsets, scales, block starts, A^T, row ranges,
        b)."""
        return (self._idx, self._mid, self._inv_half, self._starts, self._a_t, self._row_lo,
                self._row_hi, self._b)

    @property
    def kernel(self) -> RbfKernel:
        """The `RbfKernel` of this regressor (its arrays)."""
        d = self._idx.shape[0]
        return RbfKernel(*self.kernel_args, np.zeros(d + self._starts.shape[0]),
                         np.zeros(self._b.shape[0]), np.zeros(d + 1, dtype=np.int64))


@dataclass(frozen=True)
class RBFNetwork(_Compiled):
    """A Gaussian RBF regressor S: R^d -> R^m on the input box [lo, hi].

    Attributes:
        centres: centres mu_i in normalised coordinates, shape (m, d), inside [-1, 1]^d.
        widths: widths sigma_i in normalised coordinates, shape (m,).
        lo, hi: the input box in physical units, shape (d,) each; an input x is normalised as
            (x - (hi + lo)/2) / ((hi - lo)/2) before evaluation.
    """

    centres: np.ndarray
    widths: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        m, d = self.centres.shape
        if self.widths.shape != (m,) or self.lo.shape != (d,) or self.hi.shape != (d,):
            raise ValueError(
                f"RBFNetwork shapes disagree: centres {self.centres.shape}, widths "
                f"{self.widths.shape}, lo {self.lo.shape}, hi {self.hi.shape}"
            )
        if not np.all(self.hi > self.lo):
            raise ValueError(f"RBFNetwork input box needs hi > lo, got lo={self.lo}, hi={self.hi}")
        if not np.all(self.widths > 0):
            raise ValueError("RBFNetwork widths must be positive")
        # Precomputed terms of |x - mu|^2 / sigma^2 = (|x|^2 - 2 mu.x + |mu|^2) / sigma^2.
        inv_s2 = 1.0 / self.widths**2
        object.__setattr__(self, "_mid", (self.hi + self.lo) / 2)
        object.__setattr__(self, "_inv_half", 2.0 / (self.hi - self.lo))
        object.__setattr__(self, "_a", 2.0 * self.centres * inv_s2[:, None])
        object.__setattr__(self, "_b", -np.sum(self.centres**2, axis=1) * inv_s2)
        object.__setattr__(self, "_inv_s2", inv_s2)
        # For the compiled kernel: one block, |x|^2 as the last input.
        object.__setattr__(self, "_a_t", np.ascontiguousarray(
            np.hstack([self._a, -inv_s2[:, None]]).T))
        object.__setattr__(self, "_idx", np.arange(d, dtype=np.int64))
        object.__setattr__(self, "_starts", np.zeros(1, dtype=np.int64))
        object.__setattr__(self, "_row_lo", np.zeros(d + 1, dtype=np.int64))
        object.__setattr__(self, "_row_hi", np.full(d + 1, m, dtype=np.int64))

    @property
    def size(self) -> int:
        """Number of nodes m."""
        return self.centres.shape[0]

    @property
    def input_dim(self) -> int:
        """Input dimension d."""
        return self.centres.shape[1]

    @classmethod
    def halton(
        cls,
        m: int,
        lo: np.ndarray,
        hi: np.ndarray,
        *,
        seed: int | np.random.Generator = 0,
        width_scale: float = 1.0,
    ) -> RBFNetwork:
        """A network of ``m`` >= 2 nodes with scrambled-Halton centres (`scrambled_halton`,
        seeded by ``seed``) on the box [lo, hi] (physical units, shape (d,)) and equal widths
        of ``width_scale`` times the centres' mean nearest-neighbour distance (normalised
        units)."""
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        if m < 2:
            raise ValueError(f"an RBF network needs at least 2 nodes, got m={m}")
        if width_scale <= 0:
            raise ValueError(f"width_scale must be positive, got {width_scale}")
        centres = 2.0 * scrambled_halton(m, lo.size, seed) - 1.0
        sigma = width_scale * float(np.mean(nearest_neighbour_distances(centres)))
        return cls(centres=centres, widths=np.full(m, sigma), lo=lo, hi=hi)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """S(x) for one input x of shape (d,) -> (m,), or a batch (N, d) -> (N, m)."""
        x = np.asarray(x, dtype=float)
        if x.ndim == 1:
            out = np.empty(self.size)
            _kernels.rbf_bank(x, *self.kernel_args, out)
            return out
        xn = (x - self._mid) * self._inv_half
        sq = np.sum(xn * xn, axis=1)
        return np.exp(xn @ self._a.T + self._b - sq[:, None] * self._inv_s2)

    def reference(self, x: np.ndarray) -> np.ndarray:
        """S(x) for one input (d,) by the textbook formula of Lemma 3 (a test oracle), (m,)."""
        xn = (np.asarray(x, dtype=float) - self._mid) * self._inv_half
        d2 = np.sum((xn[None, :] - self.centres) ** 2, axis=1)
        return np.exp(-d2 / self.widths**2)


class RBFBank(_Compiled):
    """Several RBF networks evaluated together on slices of one input vector: network k sees
    ``v[indices[k]]``. The result is the concatenation [S_1(v[i_1]); ...; S_K(v[i_K])].

    One matrix-vector product and one exp for all of them (the rotational S11, S12, S13 of
    eq. (24) are 1536 nodes in all): |x - mu|^2 / sigma^2 is expanded as
    (|x|^2 - 2 mu.x + |mu|^2) / sigma^2 with the block norms |x_k|^2 as extra inputs.

    Args:
        networks: the networks, in output order.
        indices: for each network, the positions of its inputs in v (length d_k each).
    """

    def __init__(self, networks: list[RBFNetwork], indices: list[list[int]]) -> None:
        if len(networks) != len(indices):
            raise ValueError("RBFBank needs one index list per network")
        for k, (net, idx) in enumerate(zip(networks, indices)):
            if len(idx) != net.input_dim:
                raise ValueError(
                    f"network {k} has {net.input_dim} inputs but {len(idx)} indices were given"
                )
        self.networks = list(networks)
        self._idx = np.concatenate([np.asarray(i, dtype=np.int64) for i in indices])
        self._mid = np.concatenate([n._mid for n in networks])
        self._inv_half = np.concatenate([n._inv_half for n in networks])
        dims = [n.input_dim for n in networks]
        self._starts = np.cumsum([0] + dims[:-1]).astype(np.int64)
        total_in, total_out, nk = sum(dims), sum(n.size for n in networks), len(networks)
        a = np.zeros((total_out, total_in + nk))
        row_lo = np.zeros(total_in + nk, dtype=np.int64)
        row_hi = np.zeros(total_in + nk, dtype=np.int64)
        row = col = 0
        for k, net in enumerate(networks):
            rows = slice(row, row + net.size)
            a[rows, col:col + net.input_dim] = net._a
            a[rows, total_in + k] = -net._inv_s2
            row_lo[col:col + net.input_dim] = row_lo[total_in + k] = row
            row_hi[col:col + net.input_dim] = row_hi[total_in + k] = row + net.size
            row += net.size
            col += net.input_dim
        self._a = a
        self._a_t = np.ascontiguousarray(a.T)
        self._row_lo, self._row_hi = row_lo, row_hi
        self._b = np.concatenate([n._b for n in networks])
        self.sizes = [n.size for n in networks]

    @property
    def size(self) -> int:
        """Total number of nodes."""
        return self._b.size

    def __call__(self, v: np.ndarray) -> np.ndarray:
        """The stacked regressor for one input vector v, shape (sum m_k,)."""
        out = np.empty(self._b.size)
        _kernels.rbf_bank(np.asarray(v, dtype=float), *self.kernel_args, out)
        return out

    def reference(self, v: np.ndarray) -> np.ndarray:
        """The same in numpy (a test oracle), shape (sum m_k,)."""
        xn = (v[self._idx] - self._mid) * self._inv_half
        sq = np.add.reduceat(xn * xn, self._starts)
        return np.exp(self._a @ np.concatenate([xn, sq]) + self._b)
