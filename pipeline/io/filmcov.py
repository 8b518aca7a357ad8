"""The film reduction's share of the readings' covariance, correlated within a photograph.

Readings taken through one film reduction share its errors: every reading on a framelet moves
with that framelet's adjusted transform, and framelets of one photograph are tied together by the
adjustment. Per photograph the covariance of its readings' (a, b) is therefore

    Σ = diag(σ_ind²) + F C Fᵀ,

with σ_ind the independent (pointing) part, C the covariance of the photograph's film parameters
(each framelet's x, y, skew, t_a, t_b and the edge-data offset) and F the readings' Jacobian
∂(a, b)/∂parameters (five non-zero columns per reading). ``measurements.csv`` carries the
marginal σ (√(σ_ind² + mean film variance)); ``film_covariance.npz`` beside it carries F and C so
that the attitude's sandwich covariance uses the correlated form.

File layout (numpy ``.npz``): ``feature_id``, ``photo_id`` (n,) str; ``column`` (n,) int, the
first of the reading's five parameters in its photograph's C; ``jacobian_mm`` (n, 2, 5);
``sigma_independent_mm`` (n,); and ``cov_<photo_id>`` (P, P) per photograph.

Distortion is removed from the readings after this point; its Jacobian differs from identity by
< 1e-4 and is taken as identity here.
"""
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import InputError
from pipeline.io.files import FILE_MODE

FILE = "film_covariance.npz"


@dataclass
class FilmCovariance:
    feature_id: np.ndarray
    photo_id: np.ndarray
    column: np.ndarray
    jacobian_mm: np.ndarray
    sigma_independent_mm: np.ndarray
    cov: dict                     # photo_id → (P, P)

    def blocks(self, feature_id, photo_id):
        """For readings given by (feature_id, photo_id) arrays (in the solver's order): the
        independent σ of each and, per photograph, (reading indices, F (2m, P), C)."""
        key = {(f, p): i for i, (f, p) in enumerate(zip(self.feature_id, self.photo_id))}
        rows = np.array([key.get((f, p), -1) for f, p in zip(feature_id, photo_id)])
        if np.any(rows < 0):
            i = int(np.flatnonzero(rows < 0)[0])
            raise KeyError(f"reading of {feature_id[i]!r} on {photo_id[i]!r} is not in {FILE}")
        out = []
        for pid in np.unique(photo_id):
            idx = np.flatnonzero(photo_id == pid)
            C = self.cov[pid]
            F = np.zeros((idx.size, 2, C.shape[0]))
            cols = self.column[rows[idx]][:, None] + np.arange(5)
            F[np.arange(idx.size)[:, None, None], np.arange(2)[None, :, None], cols[:, None, :]] = \
                self.jacobian_mm[rows[idx]]
            out.append((idx, F.reshape(-1, C.shape[0]), C))
        return self.sigma_independent_mm[rows], out


def write_film_covariance(path, feature_id, photo_id, column, jacobian_mm, sigma_independent_mm, cov):
    """Write the file atomically (temporary file, then rename)."""
    path = Path(path)
    arrays = {"feature_id": np.asarray(feature_id, str), "photo_id": np.asarray(photo_id, str),
              "column": np.asarray(column, np.int64), "jacobian_mm": np.asarray(jacobian_mm, float).reshape(-1, 2, 5),
              "sigma_independent_mm": np.asarray(sigma_independent_mm, float)}
    arrays.update({f"cov_{pid}": np.asarray(C, float) for pid, C in cov.items()})
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.fchmod(fd, FILE_MODE)
    with os.fdopen(fd, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)


def read_film_covariance(site_dir):
    """The site's ``film_covariance.npz``, checked; None when the site has none."""
    path = Path(site_dir) / FILE
    if not path.exists():
        return None
    try:
        z = np.load(path, allow_pickle=False)
        names = set(z.files)
    except (OSError, ValueError, zipfile.BadZipFile) as e:
        raise InputError(path, f"cannot read: {e}") from None
    need = ["feature_id", "photo_id", "column", "jacobian_mm", "sigma_independent_mm"]
    missing = [k for k in need if k not in names]
    if missing:
        raise InputError(path, f"missing array(s) {missing}; expected {need} and cov_<photo_id>")
    fc = FilmCovariance(*(z[k] for k in need), {k[4:]: z[k] for k in names if k.startswith("cov_")})
    n = fc.feature_id.size
    if not (fc.photo_id.size == fc.column.size == fc.sigma_independent_mm.size == n
            and fc.jacobian_mm.shape == (n, 2, 5)):
        raise InputError(path, f"arrays of unequal length: expected {n} readings, jacobian_mm (n, 2, 5)")
    for i, (pid, c) in enumerate(zip(fc.photo_id, fc.column)):
        C = fc.cov.get(pid)
        if C is None or C.ndim != 2 or C.shape[0] != C.shape[1] or not 0 <= c <= C.shape[0] - 5:
            raise InputError(path, f"reading {i} ({fc.feature_id[i]} on {pid}): no cov_{pid} "
                             f"of its parameters (column {c})")
    if not np.all(np.isfinite(fc.jacobian_mm)) or not np.all(fc.sigma_independent_mm > 0):
        raise InputError(path, "jacobian_mm must be finite and sigma_independent_mm positive")
    return fc
