"""Self-calibrating bundle adjustment (Brown 1958; Kenefick, Gyer & Harp 1971) and the precision simulator.

Modules, in the order of the computation:

- :mod:`.rotation` — the orientation matrix T(φ, ω, κ) as Kenefick writes it, with its partials.
- :mod:`.collinearity` — the observation equations with the inner cone (Kenefick 1971 eq. 1) and
  their analytic Jacobians for the three parameter blocks (inner cone, exposures, points).
- :mod:`.block` — a block: observations, parameters, which of them are fixed, free or observed a
  priori with their full covariance (Kenefick 1971 eqs. 3–8).
- :mod:`.orbitbound` — exposure stations bound to one orbit per pass (Light 1972b eq. 5c): the
  pass's state, clock bias and rate as a parameter group (:class:`~.orbitbound.Pass`), station
  covariances from in-track / cross-track / radial terms.
- :mod:`.cycle` — a sequence's exposures on one camera cycle: the posterior polygon of (τ₀, τ₁)
  that truncated times bound, its centroid and covariance (the passes' time model on a site).
- :mod:`.siteblock` — a Lunar Orbiter site as a block: stations bound to each sequence's orbit,
  attitude per sequence or per photograph, results in Jones' terms.
- :mod:`.normal` — the normal equations reduced by eliminating the points (Kenefick 1971 §2.2).
- :mod:`.cholesky` — the reduced system factored by Cholesky, dense or sparse (CHOLMOD).
- :mod:`.solver` — Levenberg–Marquardt iterations, convergence on σ₀, robust weights, covariances.
- :mod:`.datum` — minimal constraints and inner constraints (S-transformation).
- :mod:`.diagnose` — weak geometry found in the reduced system (Kenefick 1971 §2.3).
- :mod:`.calibration` — balanced radial distortion, c′, decentering profile, phase angle, with σ.
- :mod:`pipeline.synthetic.precision` — the convergent-photography precision simulator (Kenefick 1971 §4).
- :mod:`.readings` — a block from files (a-priori exterior orientation, camera file, measurements).
- :mod:`pipeline.commands.calibrate` — ``lunarshape calibrate``.

Frames and units. Object space is a right-handed Cartesian frame in km (the simulator's is local
level: X along the track, Y across it, Z up; with orbit-bound passes it is the Moon's body-fixed
selenographic frame of :mod:`pipeline.geometry.orbit`). Image space: (x, y) in mm on the positive, about the
indicated principal point, as in ``measurements.csv`` (x = a, y = b). The camera frame's z axis
points from the image through the lens backwards, away from the object, so an object in front of
the camera has U_z < 0. Angles in radians.
"""
