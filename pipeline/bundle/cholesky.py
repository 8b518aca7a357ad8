"""Cholesky factorisation of the reduced camera system: dense (LAPACK) or sparse (CHOLMOD).

The system is first scaled to a unit diagonal (Jacobi), which makes the pivots comparable across
parameters of different units (k₃ multiplies r⁶ ≈ 10⁹ mm⁶) and makes "pivot / diagonal" the
fraction of a parameter's information not explained by the parameters eliminated before it.
A pivot that is not positive, or smaller than ``tiny``, is a singular system: :class:`Singular`
is raised with the index of the parameter where it failed. The default 1e-8 of the diagonal (the
parameter keeps less than 1e-8 of its information, its σ inflated 10⁴ times) lies between the
pivots an exactly singular reduced system shows after rounding (about 1e-9) and those of the
weakest real design here (Apollo 14 at one κ: 3e-7).

The sparse path uses CHOLMOD (SuiteSparse, through scikit-sparse) with its fill-reducing ordering;
where scikit-sparse is not installed the sparse system is factored densely (a warning in the log).
CHOLMOD's supernodal factorisation calls the system's BLAS (``libblas.so.3``): with the reference
BLAS the 6,008-order system of the 1,000-photograph benchmark took 0.70 s, with OpenBLAS 0.17 s,
so the Makefile installs Debian's OpenBLAS.
Dense factorisations (order ≤ :data:`DENSE_MAX`) run on one BLAS thread: LAPACK's blocked Cholesky
of a small matrix issues many short BLAS calls, and on a busy machine waking a second BLAS
thread for each made a 188 × 188 factorisation take a second instead of half a millisecond
(:func:`pipeline.blas.one_blas_thread`).

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2.2 ("the reduced normal equations").
"""
import logging

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from pipeline.blas import one_blas_thread

log = logging.getLogger(__name__)

try:
    from sksparse.cholmod import CholmodNotPositiveDefiniteError, cholesky as _cholmod
except ImportError:          # pragma: no cover - exercised only where scikit-sparse is missing
    _cholmod = None
    CholmodNotPositiveDefiniteError = None

#: the reduced system is factored densely up to this order, sparsely (CHOLMOD) beyond
DENSE_MAX = 400


class Singular(Exception):
    """The reduced system is singular (or numerically so) at parameter ``index``."""

    def __init__(self, index, message):
        self.index = index
        super().__init__(message)


class Factor:
    """A factored, Jacobi-scaled symmetric positive-definite matrix; :meth:`solve` solves the original."""

    def __init__(self, S, tiny=1e-8):
        self.sparse = sp.issparse(S)
        d = S.diagonal() if self.sparse else np.diag(S).copy()
        bad = np.flatnonzero(~(d > 0))
        if bad.size:
            raise Singular(int(bad[0]), f"parameter {int(bad[0])} has no information (zero diagonal)")
        self.scale = 1.0 / np.sqrt(d)
        self.n = d.size
        if self.sparse and _cholmod is not None:
            D = sp.diags(self.scale)
            A = (D @ S @ D).tocsc()
            try:
                self._f = _cholmod(A)
            except CholmodNotPositiveDefiniteError as e:
                col = _column_of(str(e))
                raise Singular(col, f"not positive definite (CHOLMOD: {e})") from None
            piv = self._f.D()
            p = self._f.P()
            bad = np.flatnonzero(~(piv > tiny))
            if bad.size:
                raise Singular(int(p[bad[0]]), "numerically singular (pivot "
                               f"{piv[bad[0]]:.3g} of a unit diagonal)")
            self.pivots = np.empty_like(piv)
            self.pivots[p] = piv
            self._dense = None
        else:
            A = S.toarray() if self.sparse else S
            A = A * self.scale[:, None] * self.scale[None, :]
            try:
                with one_blas_thread():
                    L = np.linalg.cholesky(A)
            except np.linalg.LinAlgError:
                col = _first_bad_pivot(A)
                raise Singular(col, "not positive definite") from None
            piv = np.diag(L) ** 2
            bad = np.flatnonzero(~(piv > tiny))
            if bad.size:
                raise Singular(int(bad[0]), f"numerically singular (pivot {piv[bad[0]]:.3g} of a unit diagonal)")
            self.pivots = piv
            self._dense = L
            self._A = A

    def solve(self, B):
        """S⁻¹ B for a vector or a matrix of right-hand sides."""
        B = np.asarray(B, float)
        s = self.scale if B.ndim == 1 else self.scale[:, None]
        Bs = B * s
        if self._dense is not None:
            with one_blas_thread():
                X = sla.cho_solve((self._dense, True), Bs)
        else:
            X = self._f(Bs)
        return np.asarray(X) * s

    def inverse_diagonal_block(self, idx):
        """The block of S⁻¹ on the indices ``idx`` (solved with unit vectors; never the whole inverse)."""
        idx = np.asarray(idx, int)
        E = np.zeros((self.n, idx.size))
        E[idx, np.arange(idx.size)] = 1.0
        return self.solve(E)[idx]

    def dense_scaled(self):
        """The scaled matrix (unit diagonal) when it was factored densely, else None."""
        return getattr(self, "_A", None)


def _first_bad_pivot(A):
    """Index of the first pivot of an LDLᵀ elimination that is not positive."""
    n = A.shape[0]
    lo, hi = 0, n
    while hi - lo > 1:             # bisection on leading principal minors: log n factorisations
        mid = (lo + hi) // 2
        try:
            np.linalg.cholesky(A[:mid, :mid])
            lo = mid
        except np.linalg.LinAlgError:
            hi = mid
    return lo


def _column_of(text):
    import re
    m = re.search(r"column (\d+)", text)
    return int(m.group(1)) if m else -1
