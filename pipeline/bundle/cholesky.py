"""Cholesky factorisation of the reduced camera system: dense (LAPACK) or sparse (SuperLU, or CHOLMOD).

The system is first scaled to a unit diagonal (Jacobi), which makes the pivots comparable across
parameters of different units (k₃ multiplies r⁶ ≈ 10⁹ mm⁶) and makes "pivot / diagonal" the
fraction of a parameter's information not explained by the parameters eliminated before it.
A pivot that is not positive, or smaller than ``tiny``, is a singular system: :class:`Singular`
is raised with the index of the parameter where it failed. The default 1e-8 of the diagonal (the
parameter keeps less than 1e-8 of its information, its σ inflated 10⁴ times) lies between the
pivots an exactly singular reduced system shows after rounding (about 1e-9) and those of the
weakest real design here (Apollo 14 at one κ: 3e-7).

The sparse path (:func:`sparse_backend`) is SciPy's SuperLU by default — it ships in SciPy's
wheel, so nothing is compiled at installation — run as a symmetric LDLᵀ: the minimum-degree
ordering of A + Aᵀ, no row pivoting (``diag_pivot_thresh=0``, ``SymmetricMode``), so that U's
diagonal holds the Cholesky pivots D in the permuted order, tested as the dense ones are. Where the
optional extra ``lunarshape[cholmod]`` (scikit-sparse, which compiles against SuiteSparse) is
installed, CHOLMOD's supernodal Cholesky is used instead; ``LUNARSHAPE_SPARSE=superlu`` or
``cholmod`` forces one (the benchmark runs both). CHOLMOD calls the system's BLAS
(``libblas.so.3``): with the reference BLAS the 6,008-order system of the 1,000-photograph
benchmark took 0.70 s, with OpenBLAS 0.17 s; SuperLU calls the OpenBLAS of SciPy's wheel.
Dense factorisations (order ≤ :data:`DENSE_MAX`) run on one BLAS thread: LAPACK's blocked Cholesky
of a small matrix issues many short BLAS calls, and on a busy machine waking a second BLAS
thread for each made a 188 × 188 factorisation take a second instead of half a millisecond
(:func:`pipeline.blas.one_blas_thread`).

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2.2 ("the reduced normal equations").
"""
import functools
import logging

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from pipeline.blas import one_blas_thread
from pipeline.errors import InputError

log = logging.getLogger(__name__)

#: the reduced system is factored densely up to this order, sparsely (:func:`sparse_backend`) beyond
DENSE_MAX = 400
#: the sparse factorisations, the preferred first
SPARSE_BACKENDS = ("cholmod", "superlu")


def sparse_backend():
    """The sparse factorisation in use: ``LUNARSHAPE_SPARSE`` if set (``cholmod`` or ``superlu``),
    else CHOLMOD where scikit-sparse is installed, else SuperLU."""
    import os
    want = os.environ.get("LUNARSHAPE_SPARSE", "").strip().lower()
    if want and want not in SPARSE_BACKENDS:
        raise InputError("LUNARSHAPE_SPARSE", f"= {want!r} (the environment): expected one of {SPARSE_BACKENDS}")
    if want == "superlu":
        return "superlu"
    if _cholmod_module() is not None:
        return "cholmod"
    if want == "cholmod":
        raise InputError("LUNARSHAPE_SPARSE", "= 'cholmod' (the environment), but scikit-sparse is not installed "
                         "(pip install 'lunarshape[cholmod]', which compiles against SuiteSparse)")
    return "superlu"


@functools.lru_cache(maxsize=1)
def _cholmod_module():
    """scikit-sparse's cholmod module, or None; looked for once (a failed import is not cached by
    Python, and a factorisation is made at every iteration)."""
    try:
        from sksparse import cholmod
    except ImportError:
        return None
    return cholmod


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
        self.backend = sparse_backend() if self.sparse else "dense"
        if self.sparse:
            D = sp.diags(self.scale)
            A = (D @ S @ D).tocsc()
            piv, order = (self._cholmod if self.backend == "cholmod" else self._superlu)(A)
            bad = np.flatnonzero(~(piv > tiny))
            if bad.size:
                raise Singular(int(order[bad[0]]), "numerically singular (pivot "
                               f"{piv[bad[0]]:.3g} of a unit diagonal)")
            self.pivots = np.empty_like(piv)
            self.pivots[order] = piv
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

    def _cholmod(self, A):
        """CHOLMOD's LDLᵀ of A: (pivots, the parameter of each) in its fill-reducing order."""
        cm = _cholmod_module()
        try:
            self._f = cm.cholesky(A)
        except cm.CholmodNotPositiveDefiniteError as e:
            col = _column_of(str(e))
            if col >= 0:
                raise Singular(col, f"not positive definite (CHOLMOD: {e})") from None
        else:
            return self._f.D(), self._f.P()
        # CHOLMOD's supernodal failure names no column: SuperLU's elimination finds the parameter
        self.backend = "superlu"
        return self._superlu(A)

    def _superlu(self, A):
        """SuperLU's LU of A without row pivoting: U's diagonal is LDLᵀ's D of A[q][:, q], q the
        inverse of its column permutation. Returns (pivots, q)."""
        from scipy.sparse.linalg import splu
        try:
            lu = splu(A, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        except RuntimeError as e:                     # "Factor is exactly singular"
            raise Singular(-1, f"not positive definite (SuperLU: {e})") from None
        q = np.argsort(lu.perm_c)
        if not np.array_equal(lu.perm_r, lu.perm_c):  # it pivoted: A is not positive definite
            k = int(np.flatnonzero(lu.perm_r != lu.perm_c)[0])
            raise Singular(int(q[k]), "not positive definite (SuperLU pivoted off the diagonal)")
        self._f = lu.solve
        return lu.U.diagonal(), q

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
