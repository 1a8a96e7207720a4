"""The Levenberg-Marquardt solver both bundle adjustments use: one loop, one damped Schur solve.

:func:`minimise` is the loop (damping, predicted decrease, accept/reject, the tolerances
and the exits) for any problem with the :class:`Problem` methods; :class:`SchurSolver`
builds the normal equations of image-space residuals and solves the damped system with
the Schur complement on the points. :func:`update_damping` is the damping rule, shared
with the keypoint adjustment (which runs many small problems at once).
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

log = logging.getLogger(__name__)


def update_damping(lam, nu, accepted, gain):
    """Ceres' trust-region update written for a damping factor ``lam`` (1 / radius).

    After an accepted step (``gain`` = actual / predicted decrease) the damping shrinks
    by ``max(1/3, 1 - (2 gain - 1)^3)`` and ``nu`` resets to 2; after a rejected one it
    grows by ``nu``, which doubles. Works element-wise on arrays (one problem per
    element: KA's tracks) and on scalars (BA); returns ``(lam, nu)``.
    """
    lam, nu = np.asarray(lam, np.float64), np.asarray(nu, np.float64)
    accepted, gain = np.asarray(accepted, bool), np.asarray(gain, np.float64)
    with np.errstate(over="ignore", invalid="ignore"):
        shrink = np.maximum(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
    return np.where(accepted, lam * shrink, lam * nu), np.where(accepted, 2.0, nu * 2.0)


@dataclass
class Step:
    """A proposed step: the candidate parameters, the decrease the local model predicts,
    and the step's and the current parameters' norms (for the parameter tolerance)."""

    params: Any
    predicted: float
    norm: float
    params_norm: float


class Problem(Protocol):
    """What :func:`minimise` needs of a least-squares problem (parameters are opaque to it)."""

    def evaluate(self, params) -> tuple[float, Any]:
        """``(cost, state)`` at ``params``; ``state`` feeds :meth:`linearise`."""

    def linearise(self, params, state) -> Any:
        """The local model at ``params`` (normal equations), reused until a step is accepted."""

    def propose(self, params, state, lin, lam: float) -> Step | None:
        """The step of the system damped by ``lam``; None when it cannot be solved (then the
        damping grows, as after a rejected step)."""


@dataclass
class Result:
    params: Any
    state: Any
    initial_cost: float
    final_cost: float
    iterations: int
    accepted_steps: int
    stop: str                # why it stopped: one of STOPS
    failed_solves: int = 0   # damped systems that were not positive definite


#: Why :func:`minimise` stopped (``Result.stop``).
STOPS = ("function_tolerance", "parameter_tolerance", "max_damping", "max_iterations")


#: Damping of the first step, and the damping beyond which a rejected step ends the run.
INITIAL_DAMPING, MAX_DAMPING = 1e-4, 1e16
#: The least fraction of the predicted decrease a step must achieve to be accepted.
MIN_GAIN = 1e-3


def minimise(problem: Problem, params, max_iterations: int, function_tolerance: float,
             parameter_tolerance: float = 0.0, name: str = "LM") -> Result:
    """Levenberg-Marquardt from ``params``.

    Stops when the local model predicts less than ``function_tolerance * cost``, when an
    accepted step gains less than that or is no longer than ``parameter_tolerance *
    (|x| + parameter_tolerance)`` (Ceres' semantics), when the damping exceeds
    :data:`MAX_DAMPING`, or after ``max_iterations``.
    """
    cost, state = problem.evaluate(params)
    cost0, lam, nu = cost, INITIAL_DAMPING, 2.0
    ftol, ptol = float(function_tolerance), float(parameter_tolerance)
    it, accepted, failed, lin, stop = 0, 0, 0, None, "max_iterations"
    for it in range(int(max_iterations)):
        if lin is None:
            lin = problem.linearise(params, state)
        step = problem.propose(params, state, lin, lam)
        if step is None:   # the damped system is not positive definite: damp more
            failed += 1
            lam, nu = (float(v) for v in update_damping(lam, nu, False, 0.0))
            log.debug("%s it %d: no step (not positive definite) lam %.3g", name, it, lam)
            if lam > MAX_DAMPING:
                stop = "max_damping"
                break
            continue
        if not step.predicted > ftol * cost:
            stop = "function_tolerance"
            break   # the model predicts no useful decrease: converged
        new_cost, new_state = problem.evaluate(step.params)
        actual = cost - new_cost
        gain = actual / step.predicted
        log.debug("%s it %d: cost %.6g pred %.4g actual %.4g lam %.3g", name, it, cost, step.predicted,
                  actual, lam)
        accept = actual > 0 and gain > MIN_GAIN
        lam, nu = (float(v) for v in update_damping(lam, nu, accept, gain))
        if accept:
            params, state, lin = step.params, new_state, None
            accepted += 1
            small, flat = step.norm <= ptol * (step.params_norm + ptol), actual <= ftol * cost
            cost = new_cost
            if flat or small:
                stop = "function_tolerance" if flat else "parameter_tolerance"
                break
        elif lam > MAX_DAMPING:
            stop = "max_damping"
            break
    return Result(params, state, float(cost0), float(cost), it + 1, accepted, stop, failed)


class SchurSolver:
    """Normal equations and damped steps, with the Schur complement on the points (3x3 blocks).

    The reduced camera system is ``S - W V^-1 W^T``. Its second term is summed over the
    pairs of observations of one point: observations a and b of point p add
    ``W_a V_p^-1 W_b^T`` at the parameter rows of a and the columns of b. The pairs,
    keyed by which parameter rows their two observations have, are found once with a
    sparse 0/1 matrix that sums each key's products; a solve forms the small products in
    batches and multiplies (one solve of the default's height prior 0.45 -> 0.30 s against
    the sparse product ``Y W^T``, whose symbolic phase alone cost as much as its numeric one).

    The reduced system is dense (n x n, a dense Cholesky) below ``banded_min_size`` parameters
    and a band matrix above it (:class:`_Band`), unless its band is too wide (intrinsics that
    every camera shares, exhaustive pairs). Dense on a long route costs n^3: the height-prior
    BA of a 1000-frame route took 202 s dense and 58 s banded, with the same model to 1e-9.
    """

    _BATCH = 1 << 15   # pairs per batch: bounds the memory of the (nc x nc) products

    def __init__(self, obs, layout, n_pts: int, banded_min_size: int | None = None):
        """``obs.pt``: each observation's point; ``layout.ridx`` (M, nc): its camera-side
        parameter indices (``layout.nr`` where fixed); ``n_pts``: the number of points;
        ``banded_min_size``: from this many camera-side parameters on, the reduced system is
        a band matrix when its band is narrow (:class:`_Band`; None: always dense)."""
        import scipy.sparse as sp

        self.op, self.ridx, self.nr, self.n_pts = obs.pt, layout.ridx, layout.nr, n_pts
        n_obs = len(self.op)
        size = self.nr + 1
        rows, grp = np.unique(self.ridx, axis=0, return_inverse=True)
        grp = grp.ravel().astype(np.int64)
        # every pair a < b (in point order) of observations of the same point
        order = np.argsort(self.op, kind="stable")
        counts = np.bincount(self.op, minlength=n_pts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        pos = np.arange(n_obs)
        later = first + counts[self.op[order]] - pos - 1
        a = np.repeat(pos, later)
        b = a + 1 + np.arange(len(a)) - np.repeat(np.cumsum(later) - later, later)
        self.point_order, self.pa, self.pb = order, a, b   # pairs index the point-ordered observations
        keys, key_of_pair = np.unique(grp[order[a]] * len(rows) + grp[order[b]], return_inverse=True)
        key_of_pair = key_of_pair.ravel()
        self.batches = []   # (first pair, end, the batch's key-summing matrix)
        for lo in range(0, len(a), self._BATCH):
            k = key_of_pair[lo:lo + self._BATCH]
            self.batches.append((lo, lo + len(k), sp.csr_matrix(
                (np.ones(len(k)), (k, np.arange(len(k)))), shape=(len(keys), len(k)))))
        ga, gb = keys // len(rows), keys % len(rows)
        self.pair_slots = (rows[ga][:, :, None] * size + rows[gb][:, None, :]).ravel()
        # each observation with itself, summed per row group
        self.diag_sum = sp.csr_matrix((np.ones(n_obs), (grp, pos)), shape=(len(rows), n_obs))
        self.diag_slots = (rows[:, :, None] * size + rows[:, None, :]).ravel()
        self.band = None
        if banded_min_size is not None and self.nr >= banded_min_size:
            self.band = _Band.plan(self.diag_slots, self.pair_slots, self.nr)

    @property
    def banded(self) -> bool:
        """Whether the reduced camera system is held and solved as a band matrix (:class:`_Band`)."""
        return self.band is not None

    @property
    def band_width(self) -> int | None:
        """Sub-diagonals of the banded reduced system (None: dense), for the statistics."""
        return None if self.band is None else self.band.width

    def add_diagonal(self, S, idx, w: float) -> None:
        """``S[i, i] += w`` for the parameters ``idx`` (distinct) of the system that
        :meth:`normal_equations` returned, dense or banded."""
        if self.band is None:
            S[idx, idx] += w
        else:
            S[0, self.band.inv[idx]] += w

    def normal_equations(self, huv, guv, a_r, a_x):
        op, ridx, nr, n_pts = self.op, self.ridx, self.nr, self.n_pts
        art = a_r.transpose(0, 2, 1)
        hx = huv @ a_x                                          # (M,2,3)
        hr = art @ (huv @ a_r)                                  # (M,nc,nc)
        hrx = art @ hx                                          # (M,nc,3)
        hxx = a_x.transpose(0, 2, 1) @ hx                       # (M,3,3)
        gr = (art @ guv[:, :, None])[..., 0]
        gx = (a_x.transpose(0, 2, 1) @ guv[:, :, None])[..., 0]
        size = nr + 1
        if self.band is None:
            ii = (ridx[:, :, None] * size + ridx[:, None, :]).ravel()
            S = np.bincount(ii, weights=hr.ravel(), minlength=size * size).reshape(size, size)[:nr, :nr]
        else:
            S = self.band.gather_groups(self.diag_sum @ hr.reshape(len(hr), -1))
        g_r = np.bincount(ridx.ravel(), weights=gr.ravel(), minlength=size)
        V = np.stack([np.bincount(op, weights=hxx[:, a, b], minlength=n_pts)
                      for a in range(3) for b in range(3)], 1).reshape(n_pts, 3, 3)
        g_x = np.stack([np.bincount(op, weights=gx[:, a], minlength=n_pts) for a in range(3)], 1)
        return S, g_r[:nr], V, g_x, hrx

    def reduced_coupling(self, hrx, Y):
        """``W V^-1 W^T`` (nr x nr) from ``hrx`` = W's blocks and ``Y`` = ``hrx @ V^-1`` per observation."""
        size = self.nr + 1
        nc = hrx.shape[1]
        ht = np.ascontiguousarray(hrx.transpose(0, 2, 1))
        y_p, ht_p = Y[self.point_order], ht[self.point_order]   # a point's observations adjacent
        acc = np.zeros((len(self.pair_slots) // (nc * nc), nc * nc))
        prod = np.empty((min(self._BATCH, len(self.pa)), nc, nc))
        for lo, hi, key_sum in self.batches:   # a preallocated product: allocation cost as much
            k = hi - lo
            np.matmul(y_p[self.pa[lo:hi]], ht_p[self.pb[lo:hi]], out=prod[:k])
            acc += key_sum @ prod[:k].reshape(k, nc * nc)
        own = self.diag_sum @ (Y @ ht).reshape(len(Y), nc * nc)
        if self.band is not None:
            return self.band.gather_pairs(acc) + self.band.gather_groups(own)
        off = np.bincount(self.pair_slots, weights=acc.ravel(), minlength=size * size).reshape(size, size)
        diag = np.bincount(self.diag_slots, weights=own.ravel(), minlength=size * size).reshape(size, size)
        return (off + off.T + diag)[:self.nr, :self.nr]

    def solve(self, S, g_r, V, g_x, hrx, lam):
        """Camera step ``dr`` and point step ``dx`` of the damped system (Schur complement); None
        when the reduced system is not positive definite in floating point.

        No least-squares fallback: its minimum-norm step along a near-null direction is set by
        rounding (and an SVD costs seconds); more damping gives a step that is not.
        """
        op, ridx, nr, n_pts = self.op, self.ridx, self.nr, self.n_pts
        dV = np.clip(np.einsum("pii->pi", V), 1e-6, 1e32)
        Vinv = np.linalg.inv(V + lam * dV[:, :, None] * np.eye(3))
        if nr:
            import scipy.linalg

            Y = hrx @ Vinv[op]                                   # (M,nc,3)
            y = (Y @ g_x[op][:, :, None])[..., 0]
            rhs = -(g_r - np.bincount(ridx.ravel(), weights=y.ravel(), minlength=nr + 1)[:nr])
            if self.band is None:
                dS = np.clip(np.diag(S), 1e-6, 1e32)
                Sch = S + np.diag(lam * dS) - self.reduced_coupling(hrx, Y)
            else:   # band rows: row 0 is the diagonal
                Sch = S - self.reduced_coupling(hrx, Y)
                Sch[0] += lam * np.clip(S[0], 1e-6, 1e32)
            try:   # not positive definite (or not finite): no step; the caller damps more
                if self.band is None:
                    dr = scipy.linalg.cho_solve(scipy.linalg.cho_factor(Sch, lower=True, check_finite=True),
                                                rhs, check_finite=False)
                else:
                    dr = self.band.solve(Sch, rhs)
            except (np.linalg.LinAlgError, ValueError):
                return None
            full = np.concatenate([dr, [0.0]])
            w = (hrx.transpose(0, 2, 1) @ full[ridx][:, :, None])[..., 0]      # (M,3)
            wt = np.stack([np.bincount(op, weights=w[:, k], minlength=n_pts) for k in range(3)], 1)
        else:
            dr = np.zeros(0)
            wt = np.zeros((n_pts, 3))
        dx = (Vinv @ (-g_x - wt)[:, :, None])[..., 0]
        return dr, dx


@dataclass
class _Band:
    """The reduced camera system as a symmetric band matrix, in reverse Cuthill-McKee order.

    Along a route, two cameras are coupled only where they see a common point, so the
    reduced system is sparse; ordered by RCM its nonzeros lie in a band of ``width``
    sub-diagonals and a banded Cholesky costs n width^2 instead of n^3 / 3 (the height prior of
    a 1000-frame route with window pairs: width 1107 for n ~6400 parameters; its tracks span
    up to 170 frames). Held in LAPACK's lower band storage,
    ``ab[i - j, j] = A[i, j]`` for ``i >= j`` (permuted indices), so no dense n x n array is made.
    """

    perm: np.ndarray      # band position -> parameter index
    inv: np.ndarray       # parameter index -> band position
    width: int
    group_src: np.ndarray   # entries of the (groups, nc*nc) per-group blocks that land in the band ...
    group_dst: np.ndarray   # ... and where (flat index into ab)
    pair_src: np.ndarray    # the same for the (keys, nc*nc) pair products of reduced_coupling ...
    pair_dst: np.ndarray
    pair_weight: np.ndarray  # ... counted twice on the diagonal (off + off^T there)

    #: above this fraction of the system's size the band is no cheaper than a dense solve
    #: (scipy's banded Cholesky against its dense one, n = 2460 / 3200: 0.046 / 0.108 s at
    #: 0.28, 0.090 / 0.105 s at 0.51, 0.257 / 0.203 s at 0.75)
    MAX_WIDTH_FRACTION = 0.5

    @classmethod
    def plan(cls, group_slots: np.ndarray, pair_slots: np.ndarray, nr: int) -> "_Band | None":
        """The band of the system whose per-group blocks and pair products land at the flat
        indices ``group_slots`` and ``pair_slots`` (row * (nr + 1) + column, ``nr``: a fixed
        parameter) of :class:`SchurSolver`; None when it is wider than ``MAX_WIDTH_FRACTION``."""
        import scipy.sparse as sp
        from scipy.sparse.csgraph import reverse_cuthill_mckee

        gr, gc = np.divmod(group_slots, nr + 1)
        pr, pc = np.divmod(pair_slots, nr + 1)
        g_ok = np.flatnonzero((gr < nr) & (gc < nr))
        p_ok = np.flatnonzero((pr < nr) & (pc < nr))
        r = np.concatenate([gr[g_ok], pr[p_ok], pc[p_ok]])
        c = np.concatenate([gc[g_ok], pc[p_ok], pr[p_ok]])
        pattern = sp.csr_matrix((np.ones(len(r), bool), (r, c)), shape=(nr, nr))
        perm = np.asarray(reverse_cuthill_mckee(pattern, symmetric_mode=True), np.int64)
        inv = np.empty(nr, np.int64)
        inv[perm] = np.arange(nr)
        width = int(np.abs(inv[r] - inv[c]).max()) if len(r) else 0
        if width > cls.MAX_WIDTH_FRACTION * nr:
            return None

        def lower(src, i, j):   # keep the entries on or below the diagonal, at their band index
            i, j = inv[i], inv[j]
            keep = i >= j
            return src[keep], (i - j)[keep] * nr + j[keep]

        group_src, group_dst = lower(g_ok, gr[g_ok], gc[g_ok])
        # a pair entry (i, j) is A[i, j] (off) and A[j, i] (off^T): once in the lower band,
        # twice where i == j
        i, j = inv[pr[p_ok]], inv[pc[p_ok]]
        pair_dst = np.abs(i - j) * nr + np.minimum(i, j)
        return cls(perm, inv, width, group_src, group_dst, p_ok, pair_dst, np.where(i == j, 2.0, 1.0))

    @property
    def size(self) -> int:
        return len(self.perm)

    def _band(self, dst, weights) -> np.ndarray:
        n = self.size
        return np.bincount(dst, weights=weights, minlength=(self.width + 1) * n).reshape(self.width + 1, n)

    def gather_groups(self, blocks: np.ndarray) -> np.ndarray:
        """Band of the per-group blocks ``(G, nc*nc)`` summed at their rows and columns."""
        return self._band(self.group_dst, blocks.ravel()[self.group_src])

    def gather_pairs(self, products: np.ndarray) -> np.ndarray:
        """Band of ``off + off^T``, ``off`` the pair products ``(keys, nc*nc)`` at their rows and columns."""
        return self._band(self.pair_dst, products.ravel()[self.pair_src] * self.pair_weight)

    def solve(self, ab: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """``A^-1 rhs`` by banded Cholesky; LinAlgError when ``A`` is not positive definite."""
        import scipy.linalg

        factor = scipy.linalg.cholesky_banded(ab, lower=True, check_finite=True)
        x = np.empty(self.size)
        x[self.perm] = scipy.linalg.cho_solve_banded((factor, True), rhs[self.perm], check_finite=False)
        return x
