"""Terrain-camera attitudes observed through a stellar camera (Light 1972b: M_ct = M · M_st · M_s).

A stellar camera fixed to the terrain camera photographs the stars at each exposure; its attitude,
turned into the object frame (the star catalogue's inertial frame to the body-fixed one: Light's
M, known from the ephemeris), is an observation S_i (object → stellar camera). The two cameras
are tied by a fixed calibration C (stellar → terrain camera, Light's M_s), so the terrain camera's
orientation is observed as

    T_i = C · S_i  ± σ_i   (each axis, rad),

and C itself — three angles φ, ω, κ as Kenefick writes an orientation (:mod:`~pipeline.bundle.rotation`) — is a
parameter group of the adjustment, solvable from the photographs (or observed a priori). The
residual of an exposure is the rotation vector of T_i (C S_i)ᵀ, to first order
r_i = vee((A − Aᵀ)/2) with A = T_i S_iᵀ Cᵀ (zero when the observation holds), and its partials
follow from ∂T/∂(φ, ω, κ) of the exposure and of C.

References
----------
Light, D. L. (1972b), Altimeter observations as orbital constraints for lunar mapping: the stellar
camera's orientation and the terrain camera's through the calibration matrix.
"""
from dataclasses import dataclass

import numpy as np

from pipeline.bundle.rotation import orientation_derivatives


def _vee_asym(A):
    """vee((A − Aᵀ)/2) of matrices (..., 3, 3): the small rotation vector of a near-identity A."""
    return 0.5 * np.stack([A[..., 2, 1] - A[..., 1, 2], A[..., 0, 2] - A[..., 2, 0], A[..., 1, 0] - A[..., 0, 1]], -1)


@dataclass
class StellarAttitudes:
    """Stellar-camera attitudes of some exposures and the calibration between the two cameras.

    Attributes
    ----------
    photos : ndarray of int (n,)
    rotations : ndarray (n, 3, 3)
        S_i, object frame → stellar camera.
    sigma_rad : ndarray (n,)
        σ of each axis of each observed attitude (Light 1972: 15–30″).
    calibration : ndarray (3,)
        φ, ω, κ of C (stellar camera → terrain camera): start values, then the adjusted ones.
    free : ndarray of bool (3,)
        Which calibration angles are adjusted (default all).
    prior : :class:`~.block.Prior` or None
        A-priori observation of the calibration angles.
    tested : bool
        Whether data snooping tests the attitudes (a group that ties photographs to one attitude,
        as a site's sequence, is a condition rather than observations: not tested).
    """

    photos: np.ndarray
    rotations: np.ndarray
    sigma_rad: np.ndarray
    calibration: np.ndarray
    free: np.ndarray = None
    prior: object = None
    line: np.ndarray = None          # source line of each attitude (for naming it in a report)
    tested: bool = True              # observations to test for blunders (False: a tie, not an observation)

    def __post_init__(self):
        self.photos = np.asarray(self.photos, np.int64)
        self.rotations = np.asarray(self.rotations, float).reshape(-1, 3, 3)
        self.sigma_rad = np.broadcast_to(np.asarray(self.sigma_rad, float), self.photos.shape).copy()
        self.calibration = np.asarray(self.calibration, float).reshape(3).copy()
        self.free = np.ones(3, bool) if self.free is None else np.asarray(self.free, bool).reshape(3)

    def without(self, i):
        """The same group less its ``i``-th attitude (one rejected as a blunder)."""
        keep = np.arange(self.photos.size) != i
        return StellarAttitudes(self.photos[keep], self.rotations[keep], self.sigma_rad[keep], self.calibration,
                                self.free, self.prior, None if self.line is None else np.asarray(self.line)[keep],
                                self.tested)


def stellar_rows(st, exterior, calibration):
    """Whitened residuals (n, 3) and partials w.r.t. the exposures' angles (n, 3, 3) and the
    calibration's (n, 3, 3) of the observed attitudes; see the module docstring."""
    T, dT = orientation_derivatives(exterior[st.photos, 0], exterior[st.photos, 1], exterior[st.photos, 2])
    C, dC = orientation_derivatives(*calibration)
    CS = np.einsum("ab,nbc->nac", C, st.rotations)                       # the observed T
    A = np.einsum("nab,ncb->nac", T, CS)                                  # T (C S)ᵀ
    s = 1.0 / st.sigma_rad[:, None]
    F = _vee_asym(A) * s
    Je = np.stack([_vee_asym(np.einsum("nab,ncb->nac", dT[..., k], CS)) for k in range(3)], -1) * s[:, :, None]
    TSt = np.einsum("nab,ncb->nac", T, st.rotations)                       # T Sᵀ
    Jc = np.stack([_vee_asym(np.einsum("nab,cb->nac", TSt, dC[..., k])) for k in range(3)], -1) * s[:, :, None]
    return F, Je, Jc
