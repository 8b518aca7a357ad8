"""A block of photographs: readings, parameters, and which parameters are fixed, free or observed.

Every parameter group may be fixed, free, or observed a priori with its own full covariance
(Kenefick 1971 eqs. 3–5 and the block-diagonal Λ̄ of eq. 6): the inner cone (one 8 × 8 matrix),
each exposure (6 × 6), each point (3 × 3). A fixed parameter keeps its value; a free one is
adjusted; an observed one is adjusted with the a-priori observation x₀ ± Λ added to the readings.

References
----------
Kenefick, Gyer & Harp (1971), NASA CR-115176, §2.1, eqs. 3–6.
"""
from dataclasses import dataclass, field, replace

import numpy as np

from pipeline.bundle.collinearity import INNER
from pipeline.errors import InputError

#: the smallest a-priori σ a block's files may give, per unit (0, where a key allows it, means fixed or
#: free). A tighter σ puts a weight 1/σ² into the normal equations beside the readings' that double
#: precision cannot carry: 1e-300 s made the prior's covariance singular, 1e-300 m the altimeter bias
#: a NaN (issue 28). Each floor is ≥ 1e3 × finer than the block's readings resolve (5 µm at 100 km:
#: 5e-8 rad, a few cm on the ground; 1 µs of time is 1.6 mm along the orbit).
SIGMA_FLOOR = {"km": 1e-6, "km/s": 1e-9, "s": 1e-6, "m": 1e-3, "rad": 1e-9}


def check_prior_sigma(sigma, path, key, unit, line=None, zero="the parameter fixed"):
    """``sigma`` itself if it is 0 or at least :data:`SIGMA_FLOOR` [unit], else an :class:`InputError`
    naming ``path``, ``key`` and ``line`` (``zero``: what a σ of 0 means for this key)."""
    floor = SIGMA_FLOOR[unit]
    if sigma is not None and 0 < sigma < floor:
        raise InputError(path, f"{key} = {sigma!r} {unit} is below what double precision can carry beside the "
                         f"readings; expected 0 ({zero}) or at least {floor:g} {unit}", line)
    return sigma


@dataclass
class Prior:
    """A-priori observations of a parameter group: values and weight matrices W = Λ⁻¹.

    ``value`` has shape (k,) or (g, k) and ``weight`` (k, k) or (g, k, k); a zero weight block
    means "not observed".
    """

    value: np.ndarray
    weight: np.ndarray

    @classmethod
    def from_covariance(cls, value, covariance):
        return cls(np.asarray(value, float), np.linalg.inv(np.asarray(covariance, float)))


@dataclass
class Block:
    """Readings and parameters of a self-calibrating bundle adjustment.

    Attributes
    ----------
    photo, point : ndarray of int (n_obs,)
        Photograph and point of each reading.
    xy_mm : ndarray (n_obs, 2)
        Readings on the positive about the indicated principal point (mm).
    sigma_mm : ndarray (n_obs,)
        σ of each coordinate of each reading (mm).
    inner : ndarray (8,)
        Current inner cone x_p, y_p, c, k₁, k₂, k₃, p₁, p₂ (:data:`~.collinearity.INNER`).
    exterior : ndarray (n_photos, 6)
        φ, ω, κ (rad), X^c, Y^c, Z^c (km).
    points : ndarray (n_points, 3)
        X, Y, Z (km).
    inner_free : ndarray of bool (8,)
        Which inner-cone parameters are carried; the others are fixed at their values.
    exterior_fixed, point_fixed : ndarray of bool (n_photos, 6), (n_points, 3)
    inner_prior, exterior_prior, point_prior : Prior or None
    passes : list of :class:`~.orbitbound.Pass`
        Exposures whose stations are bound to an orbit (Light 1972b); each pass adds its state,
        clock bias and rate as a parameter group and every station's position as an observation.
    ranges : :class:`~.orbitbound.Ranges` or None
        Laser-altimeter distances from stations to points.
    stellar : :class:`~.stellar.StellarAttitudes`, a list of them, or None
        Exposures' attitudes observed through a stellar camera, and the two cameras' calibration (a
        list: several such groups, e.g. one attitude per sequence, each photograph's held to it).
    photo_ids, point_ids : list of str
    line : ndarray of int (n_obs,) or None
        Source line of each reading (for the report of rejected readings).
    """

    photo: np.ndarray
    point: np.ndarray
    xy_mm: np.ndarray
    sigma_mm: np.ndarray
    inner: np.ndarray
    exterior: np.ndarray
    points: np.ndarray
    inner_free: np.ndarray = None
    exterior_fixed: np.ndarray = None
    point_fixed: np.ndarray = None
    inner_prior: Prior = None
    exterior_prior: Prior = None
    point_prior: Prior = None
    photo_ids: list = None
    point_ids: list = None
    line: np.ndarray = None
    notes: list = field(default_factory=list)
    passes: list = field(default_factory=list)
    ranges: object = None
    stellar: object = None

    def __post_init__(self):
        self.photo = np.asarray(self.photo, np.int64)
        self.point = np.asarray(self.point, np.int64)
        self.xy_mm = np.asarray(self.xy_mm, float).reshape(-1, 2)
        self.sigma_mm = np.broadcast_to(np.asarray(self.sigma_mm, float), self.photo.shape).copy()
        self.inner = np.asarray(self.inner, float).copy()
        self.exterior = np.asarray(self.exterior, float).reshape(-1, 6).copy()
        self.points = np.asarray(self.points, float).reshape(-1, 3).copy()
        if self.inner_free is None:
            self.inner_free = np.ones(8, bool)
        self.inner_free = np.asarray(self.inner_free, bool)
        if self.exterior_fixed is None:
            self.exterior_fixed = np.zeros(self.exterior.shape, bool)
        if self.point_fixed is None:
            self.point_fixed = np.zeros(self.points.shape, bool)
        if self.photo_ids is None:
            self.photo_ids = [str(i) for i in range(self.n_photos)]
        if self.point_ids is None:
            self.point_ids = [str(i) for i in range(self.n_points)]

    @property
    def n_photos(self):
        return self.exterior.shape[0]

    @property
    def n_points(self):
        return self.points.shape[0]

    @property
    def n_obs(self):
        return self.photo.size

    def copy(self, **changes):
        b = replace(self, **changes)
        for k in ("inner", "exterior", "points", "exterior_fixed", "point_fixed", "inner_free"):
            if k not in changes:
                setattr(b, k, getattr(self, k).copy())
        b.notes = list(self.notes)
        if "passes" not in changes:
            b.passes = [replace(p, value=p.value.copy()) for p in self.passes]
        if "stellar" not in changes and self.stellar is not None:
            one = lambda x: replace(x, calibration=x.calibration.copy())       # noqa: E731
            b.stellar = ([one(x) for x in self.stellar] if isinstance(self.stellar, (list, tuple))
                         else one(self.stellar))
        return b

    def stellar_groups(self):
        """:attr:`stellar` as a list (it may be given as one group, a list, or None)."""
        st = self.stellar
        return [] if st is None else list(st) if isinstance(st, (list, tuple)) else [st]

    def free_inner_names(self):
        return [n for n, f in zip(INNER, self.inner_free) if f]


def free_set(names):
    """The ``inner_free`` mask of a list of inner-cone names (``["xp", "yp", "c", …]``)."""
    unknown = [n for n in names if n not in INNER]
    if unknown:
        raise ValueError(f"unknown inner-cone parameter(s) {unknown}; expected names among {list(INNER)}")
    return np.array([n in names for n in INNER])
