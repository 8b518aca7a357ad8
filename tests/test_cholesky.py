"""The reduced system's factorisations (:mod:`pipeline.bundle.cholesky`): dense LAPACK, SciPy's
SuperLU run as a symmetric LDLᵀ (the default sparse path, no compiler needed) and CHOLMOD where
scikit-sparse is installed — the same solution, the same pivots (their product, the determinant,
is order-free), and a singular system named at a parameter that carries it."""
import numpy as np
import pytest
import scipy.sparse as sp

from pipeline.bundle import cholesky
from pipeline.bundle.cholesky import Factor, Singular
from pipeline.errors import InputError

BACKENDS = ["superlu"] + (["cholmod"] if cholesky._cholmod_module() is not None else [])


def _spd(n=600, seed=0):
    """A sparse SPD matrix of uneven scales, like a reduced camera system (units differ by 1e8)."""
    rng = np.random.default_rng(seed)
    A = sp.random(n, n, density=0.01, random_state=seed)
    A = A @ A.T + sp.eye(n) * 0.1
    d = sp.diags(10.0 ** rng.uniform(-4, 4, n))
    return (d @ A @ d).tocsc()


@pytest.mark.parametrize("backend", BACKENDS)
def test_sparse_factor_solves_as_dense_does(backend, monkeypatch):
    monkeypatch.setenv("LUNARSHAPE_SPARSE", backend)
    A = _spd()
    B = np.random.default_rng(1).normal(size=(A.shape[0], 3))
    f = Factor(A)
    assert f.backend == backend
    X = f.solve(B)
    Xd = np.linalg.solve(A.toarray(), B)
    assert np.allclose(X, Xd, rtol=1e-8, atol=1e-10 * np.abs(Xd).max())
    # the pivots of the unit-diagonal matrix: their log-sum is its log-determinant in any order
    dense = Factor(A.toarray())
    As = A.toarray() * dense.scale[:, None] * dense.scale[None, :]
    assert np.sum(np.log(f.pivots)) == pytest.approx(np.linalg.slogdet(As)[1], rel=1e-9, abs=1e-8)
    assert np.all(f.pivots > 0) and np.all(f.pivots <= 1.0 + 1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
def test_a_singular_sparse_system_is_named_at_one_of_its_parameters(backend, monkeypatch):
    """Parameter 17 a copy of parameter 5 (no information of its own): Singular at 5 or 17."""
    monkeypatch.setenv("LUNARSHAPE_SPARSE", backend)
    A = _spd().tolil()
    A[17, :] = A[5, :]
    A[:, 17] = A[:, 5]
    with pytest.raises(Singular) as e:
        Factor(A.tocsc())
    assert e.value.index in (5, 17), (e.value.index, str(e.value))


def test_an_unknown_backend_is_refused(monkeypatch):
    monkeypatch.setenv("LUNARSHAPE_SPARSE", "mumps")
    with pytest.raises(InputError, match="LUNARSHAPE_SPARSE"):
        cholesky.sparse_backend()


def test_the_default_needs_no_compiled_extra(monkeypatch):
    """Without scikit-sparse (the optional extra) the sparse path is SuperLU, from SciPy's wheel."""
    monkeypatch.delenv("LUNARSHAPE_SPARSE", raising=False)
    monkeypatch.setattr(cholesky, "_cholmod_module", lambda: None)
    assert cholesky.sparse_backend() == "superlu"
    monkeypatch.setenv("LUNARSHAPE_SPARSE", "cholmod")
    with pytest.raises(InputError, match="lunarshape\\[cholmod\\]"):
        cholesky.sparse_backend()
