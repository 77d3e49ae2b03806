"""The estimation-error-based adaptive scheme of Sect. 3.2, used by both subsystems.

Equations: the stable filters (12), (27), (45); the auxiliary matrix and vectors (13)-(14),
(28), (46); the leakage term L = P W_hat - Q of (15), (28), (46); the online excitation check
of Remark 1 (lambda_min(P) and the excited rank).

Discretisation (control period dt, held over each step):

* Filters l x_dot = -x + u are advanced exactly for an input that is linear between samples
  (first-order hold). With l = 10 dt a zero-order hold would make the filtered derivative
  (S - S_f)/l wrong by about dt/l = 10 %; the first-order hold is exact to O(dt^2).
* The regularisation of P^T L / |L| (Open point 5): L(0) = 0 makes it 0/0 on the first step;
  it is computed as P^T L_i / (|L_i| + eps), which is 0 there and differs from the paper's
  by a relative eps/|L_i| elsewhere (eps = 1e-9 in the controllers).
* P and Q are advanced exactly for S_f held over the step:
  P_{k+1} = a P_k + w s s^T, Q_{k+1} = a Q_k + w s y^T, a = exp(-delta dt), w = (1 - a)/delta.

The adaptive law that uses L, dW_i/dt = Gamma (S_bar e_i - c P^T L_i / |L_i|) of (30) and
(48), is part of the scheme too, so that a scheme can keep the weights in whatever form makes
it fast.

The hot spot: P is h x h with h = 1536 for the rotational subsystem. With delta = 100 the
weight of a step j old is a^j, so P is numerically of low rank (about 9 directions above
1e-15 of its trace with the paper's parameters, up to 27 in MuJoCo flights).
`LowRankScheme` keeps P = U^T M U with orthonormal rows U (r x h) and a small symmetric core
M (r x r), and r only as large as P needs:

* A new S_f is split by classical Gram-Schmidt, twice, into U^T c + v; v / |v| becomes a new
  row (M bordered), unless |v| <= 1e-12 |S_f|.
* Then the weakest direction q of M (inverse iteration on M + rtol tr(M) I) is dropped while
  |M q| <= rtol tr(M) (rtol = 1e-15, below round-off), at most two a step, and always when
  r exceeds `MAX_RANK`: a Householder reflection of the rows of U moves q onto one row, which
  is removed. Each step so adds one row and drops about one; the rank follows what P needs.
* Because the P^T L term of the adaptive law lies in the row space of U, the weights are kept
  as W_hat = W + U^T Omega, with G = U W carried along; a dropped row's Omega moves into W.
* Q is kept as U^T H + Q_perp, with Q_perp orthogonal to the rows of U (what a drop removes
  from U moves into Q_perp, so Q stays exact). Then |L_i|^2 = |U L_i|^2 + |Q_perp_i|^2 costs
  O(r), and L itself (h entries) is never formed in flight; `leak` forms it on demand.

A step so costs about five passes over the r rows of U instead of four h x h products (see
docs/control.md). `DenseScheme` is the textbook form (P as an h x h array), the test oracle;
both have one interface and agree to round-off while the numerical rank stays below
`MAX_RANK`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import _kernels


class FirstOrderFilter:
    """The filter l x_dot = -x + u of eqs. (12), (27), (45), advanced exactly over a step of
    ``dt`` (s) for an input linear between its samples (first-order hold).

    Args:
        ell: time constant l > 0, s.
        dt: step, s.
        x0: initial state, any shape (the paper starts every filter at 0; see Open point 6
            for the two that start elsewhere).
    """

    def __init__(self, ell: float, dt: float, x0: np.ndarray) -> None:
        if ell <= 0 or dt <= 0:
            raise ValueError(f"filter needs ell > 0 and dt > 0, got ell={ell}, dt={dt}")
        a = math.exp(-dt / ell)
        self._a = a
        self._b1 = 1.0 - ell * (1.0 - a) / dt  # weight of the input at the end of the step
        self._b0 = (1.0 - a) - self._b1  # weight of the input at the start
        self.x = np.array(x0, dtype=float)

    @property
    def coefficients(self) -> tuple[float, float, float]:
        """(a, b0, b1) of the step x <- a x + b0 u_start + b1 u_end."""
        return self._a, self._b0, self._b1

    def step(self, u_start: np.ndarray, u_end: np.ndarray) -> np.ndarray:
        """Advance one step with the input going linearly from u_start to u_end (arrays of
        x's shape); returns x (updated in place)."""
        _kernels.foh_step(self.x, np.asarray(u_start, dtype=float),
                          np.asarray(u_end, dtype=float), self._a, self._b0, self._b1)
        return self.x


@dataclass(frozen=True)
class Excitation:
    """The online persistent-excitation check of Remark 1 for one P matrix.

    Attributes:
        lambda_max: largest eigenvalue of P.
        lambda_min: smallest eigenvalue of P (0.0 when P is numerically rank deficient, i.e.
            below ``rtol * lambda_max``).
        rank: excited rank, the number of eigenvalues above ``rtol * lambda_max``.
        size: the dimension h of P.
    """

    lambda_max: float
    lambda_min: float
    rank: int
    size: int


#: Most rows `LowRankScheme`'s factor keeps.
MAX_RANK = 20

#: Relative eigenvalue threshold that defines the excited rank reported by `Excitation`.
RANK_RTOL = 1e-12


def _excitation(eigenvalues: np.ndarray, size: int) -> Excitation:
    lmax = float(eigenvalues.max(initial=0.0))
    if lmax <= 0.0:
        return Excitation(0.0, 0.0, 0, size)
    rank = int(np.count_nonzero(eigenvalues > RANK_RTOL * lmax))
    lmin = float(eigenvalues.min()) if rank == size else 0.0
    return Excitation(lmax, lmin, rank, size)


def _block(block: slice | None, size: int) -> slice:
    return slice(0, size) if block is None else block


class DenseScheme:
    """The estimation-error-based scheme with P stored as a dense h x h array (test oracle;
    about 3 ms a step for h = 1536). See `EstimationErrorScheme` for the interface.

    W_hat, Q and L are stored transposed, (3, h), so that each column is contiguous.
    """

    def __init__(self, size: int, delta: float, dt: float) -> None:
        self.size = size
        self._a, self._w = _decay(delta, dt)
        self.p = np.zeros((size, size))
        self._q = np.zeros((3, size))
        self._wt = np.zeros((3, size))
        self._leak = np.zeros((3, size))
        self.leak_norms = np.zeros(3)

    def advance(self, s_f: np.ndarray, y: np.ndarray) -> None:
        """`update` without using its result."""
        self.update(s_f, y)

    def update(self, s_f: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Advance P and Q with s_f (h,) and y (3,) held over the step; returns L (h, 3)."""
        self.p *= self._a
        self.p += (self._w * s_f)[:, None] * s_f
        self._q *= self._a
        self._q += (self._w * y)[:, None] * s_f
        self._leak = self._wt @ self.p - self._q
        return self._leak.T

    def estimate_then_adapt(
        self, s_bar: np.ndarray, e: np.ndarray, gain: float, c: float, eps: float,
        block: slice | None = None,
    ) -> np.ndarray:
        """Return W_hat[block]^T s_bar, then take one Euler step of the adaptive law."""
        b = _block(block, self.size)
        estimate = self._wt[:, b] @ s_bar
        leak = self._leak
        self.leak_norms = _row_norms(leak)
        self._wt -= (gain * c) * (leak @ self.p) / (self.leak_norms + eps)[:, None]
        self._wt[:, b] += (gain * e)[:, None] * s_bar
        return estimate

    @property
    def leak(self) -> np.ndarray:
        """L of the last update, shape (h, 3)."""
        return self._leak.T

    @property
    def weights(self) -> np.ndarray:
        """W_hat, shape (h, 3)."""
        return self._wt.T.copy()

    def weight_norm(self) -> float:
        """Frobenius norm of W_hat."""
        return float(np.linalg.norm(self._wt))

    def dense_p(self) -> np.ndarray:
        """P as an (h, h) array."""
        return self.p.copy()

    def excitation(self) -> Excitation:
        """lambda_min, lambda_max and excited rank of P (a full eigendecomposition)."""
        return _excitation(np.linalg.eigvalsh(self.p), self.size)


class LowRankScheme:
    """The estimation-error-based scheme with P = U^T M U of rank r <= ``max_rank`` and the
    weights W_hat = W + U^T Omega (see the module docstring). Same interface as
    `DenseScheme`; exact to round-off while the numerical rank of P stays below ``max_rank``.

    Args:
        size: h, the regressor's dimension.
        delta, dt: as `DenseScheme`.
        max_rank: most rows U keeps; beyond it the weakest direction is dropped whatever its
            size (``size`` never drops a direction that is not below ``rtol``).
        rtol: a direction q of M is dropped when |M q| <= rtol tr(M) (an error below
            round-off for the default 1e-15).

    Storage (`kernel_state`, a `tiltquad._kernels.LowRankState` of three buffers, whose
    parts `tiltquad._kernels.LowRankViews` names, and the kernels' scratch): W, Q_perp
    transposed,
    (3, h); the small coordinates Omega, G = U W, H = U Q, U L as (3, r). M, H and Q_perp
    all decay by a = exp(-delta dt) each step, so they are kept as sigma * (stored) with one
    scalar sigma (no pass over them for the decay).
    """

    def __init__(
        self, size: int, delta: float, dt: float, *, max_rank: int = MAX_RANK,
        rtol: float = 1e-15,
    ) -> None:
        if not 1 <= max_rank <= size:
            raise ValueError(f"max_rank must be in [1, {size}], got {max_rank}")
        if not 0.0 < rtol < 1.0:
            raise ValueError(f"rtol must be in (0, 1), got {rtol}")
        self.size = size
        self.max_rank = max_rank
        self.rtol = rtol
        self._a, self._w = _decay(delta, dt)
        self._buffers = _kernels.lowrank_buffers(size, max_rank)
        self._consts = (self._a, self._w, int(max_rank), float(rtol))
        self._state = _kernels.LowRankState(*self._buffers, *self._consts,
                                            _kernels.lowrank_scratch(size, max_rank))
        self._v = _kernels.LowRankViews(*_views(*self._buffers), *self._consts)

    @property
    def kernel_state(self) -> _kernels.LowRankState:
        """The arrays and constants the ``_kernels.lowrank_*`` kernels work on, in place (for
        `tiltquad.control`'s fused steps)."""
        return self._state

    @property
    def leak_norms(self) -> np.ndarray:
        """|L_i| of the last update, shape (3,)."""
        return self._v.norms

    @property
    def rank(self) -> int:
        """Current rank r of the factor U."""
        return int(self._v.scal[0])

    @property
    def decay(self) -> tuple[float, float]:
        """(a, w) of P_{k+1} = a P_k + w s s^T (`_decay`)."""
        return self._a, self._w

    @property
    def _m(self) -> np.ndarray:
        """M (r x r), unscaled."""
        r, st = self.rank, self._v
        return st.scal[1] * st.m[:r, :r]

    def update(self, s_f: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Advance P and Q with s_f (h,) and y (3,) held over the step; returns L (h, 3)
        (formed for the caller: the kernels need only its norms; `advance` does not form
        it)."""
        self.advance(s_f, y)
        return self.leak

    def advance(self, s_f: np.ndarray, y: np.ndarray) -> None:
        """`update` without forming L (what a control step does; |L_i| are in
        ``leak_norms``)."""
        _kernels.lowrank_update_buffers(*self._buffers, *self._consts,
                                        np.ascontiguousarray(s_f, dtype=float),
                                        np.asarray(y, dtype=float))

    def estimate_then_adapt(
        self, s_bar: np.ndarray, e: np.ndarray, gain: float, c: float, eps: float,
        block: slice | None = None,
    ) -> np.ndarray:
        """Return W_hat[block]^T s_bar, then take one Euler step of the adaptive law."""
        b0 = 0 if block is None else _block(block, self.size).start
        estimate = np.empty(3)
        _kernels.lowrank_adapt_buffers(*self._buffers, *self._consts,
                                       np.ascontiguousarray(s_bar, dtype=float), b0,
                                       np.asarray(e, dtype=float), gain, c, eps, estimate)
        return estimate

    @property
    def leak(self) -> np.ndarray:
        """L of the last update, shape (h, 3): sigma (U^T (M~ (G + Omega) - H~) - Q_perp~)."""
        r, st = self.rank, self._v
        sigma = st.scal[1]
        pw = (st.g[:, :r] + st.omega[:, :r]) @ st.m[:r, :r]
        return (sigma * ((pw - st.hq[:, :r]) @ st.u[:r] - st.qp)).T

    @property
    def weights(self) -> np.ndarray:
        """W_hat, shape (h, 3)."""
        r, st = self.rank, self._v
        return (st.wt + st.omega[:, :r] @ st.u[:r]).T

    def weight_norm(self) -> float:
        """Frobenius norm of W_hat, from |W|^2 + 2 <G, Omega> + |Omega|^2 (U orthonormal;
        |W|^2 is carried along and recomputed whenever a direction is dropped)."""
        return _kernels.lowrank_weight_norm(self.kernel_state)

    def dense_p(self) -> np.ndarray:
        """P as an (h, h) array (for tests)."""
        u = self._v.u[: self.rank]
        return u.T @ self._m @ u

    def orthonormality_error(self) -> float:
        """max |U U^T - I| over the current rows (for tests)."""
        u = self._v.u[: self.rank]
        return float(np.abs(u @ u.T - np.eye(self.rank)).max(initial=0.0))

    def excitation(self) -> Excitation:
        """lambda_min, lambda_max and excited rank of P from the r x r core (microseconds)."""
        lam = np.linalg.eigvalsh(self._m)
        if self.rank < self.size:
            lam = np.concatenate([lam, [0.0]])
        return _excitation(lam, self.size)


def _views(rows: np.ndarray, core: np.ndarray, vec: np.ndarray) -> tuple[np.ndarray, ...]:
    """The array fields of `_kernels.LowRankViews` as views of its buffers (the layout of
    `_kernels.lowrank_views`)."""
    n = core.shape[1]
    return (rows[:n], core[:n], core[n:n + 3], core[n + 3:n + 6], core[n + 6:n + 9],
            core[n + 9:n + 12], rows[n:n + 3], rows[n + 3:n + 6], rows[n + 6:n + 9],
            rows[n:n + 6], vec[0:3], vec[3:6], vec[6:9])


def _row_norms(x: np.ndarray) -> np.ndarray:
    """Euclidean norms of the rows of a (3, h) array: |L_i| for i = 1, 2, 3."""
    return np.sqrt(np.array([x[0] @ x[0], x[1] @ x[1], x[2] @ x[2]]))


def _decay(delta: float, dt: float) -> tuple[float, float]:
    """(a, w) of P_{k+1} = a P_k + w s s^T: a = exp(-delta dt), w = (1 - a) / delta."""
    if not delta > 0 or not dt > 0:
        raise ValueError(f"need delta > 0 and dt > 0, got delta={delta}, dt={dt}")
    a = math.exp(-delta * dt)
    return a, (1.0 - a) / delta


def EstimationErrorScheme(  # noqa: N802 - a factory that reads as the paper's name
    size: int, delta: float, dt: float, *, fast: bool = True
) -> DenseScheme | LowRankScheme:
    """The scheme of eqs. (13)-(15) for regressors of dimension ``size``: `LowRankScheme`
    (compiled kernels) when ``fast``, else the textbook `DenseScheme` (numpy, the oracle).

    Interface: ``update(s_f, y) -> L`` advances P_dot = -delta P + s_f s_f^T and
    Q_dot_i = -delta Q_i + s_f y_i (P(0) = Q(0) = 0) and returns L = P W_hat - Q (h, 3);
    ``estimate_then_adapt(s_bar, e, gain, c, eps, block)`` returns W_hat[block]^T s_bar and
    then steps W_hat_i += gain (S_bar e_i - c P^T L_i / (|L_i| + eps)) with S_bar zero outside
    ``block`` (gain = Gamma dt); ``leak`` (L), ``leak_norms`` (|L_i| as used by the last
    adaptive step), ``weights``, ``weight_norm()``, ``excitation()``.
    """
    if size < 1:
        raise ValueError(f"regressor size must be positive, got {size}")
    if fast and size >= 2:
        return LowRankScheme(size, delta, dt, max_rank=min(MAX_RANK, size))
    return DenseScheme(size, delta, dt)
