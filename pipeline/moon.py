"""Physical constants of the Moon used throughout lunarshape (one source of truth).

References
----------
Jones, R. L. (1969). NASA TN D-5243 — reference sphere of the contour charts (1735.000 km).
SPEC.md "Samples" — GM and the rotation rate adequate over a photographic sequence.
LOLA LDEM_4 README — published LOLA mean radius.
"""

#: Selenocentric gravitational parameter (km^3 s^-2); two-body is adequate over ~1 min of a sequence.
GM_KM3_S2 = 4902.80

#: Sidereal rotation rate of the Moon about its polar (z) axis (rad s^-1).
OMEGA_RAD_S = 2.6617e-6

#: Reference sphere of Jones' contour charts (km).
JONES_REFERENCE_SPHERE_KM = 1735.000

#: Published LOLA mean radius (km), the target of the LDEM_4 figure check.
LOLA_MEAN_RADIUS_KM = 1737.151

#: Reference radius of the LDEM products (km); DN are half-metres above it.
LDEM_REFERENCE_KM = 1737.4

#: Pointing error of a reading at lunar scale (m): Jones 1969, "Feature selection and size",
#: about 4 m; the simulation's reading noise and the truth readings' pointing.
POINTING_M = 4.0

# ---- physical ranges for checking input and results (generous; a value outside is an error) ----

#: Distances of the lunar surface from the centre (km): LOLA's lowest point is about 1727.7 km,
#: its highest about 1747.9 km; the range adds about 8–12 km either side for noisy estimates.
SURFACE_RADIUS_RANGE_KM = (1720.0, 1760.0)

#: Distances of an orbiting spacecraft from the centre (km): above the highest terrain, within
#: the Moon's Hill sphere (about 60,000 km).
STATION_RADIUS_RANGE_KM = (1740.0, 60000.0)

#: Speed above which no lunar orbit exists anywhere outside the surface (escape speed at 1720 km
#: is 2.39 km/s); the bound orbit itself is checked by energy.
MAX_ORBITAL_SPEED_KM_S = 2.5

#: Exposure times are seconds from an epoch of the user's choosing; beyond ±10⁹ s (32 years) a
#: time cannot be of one mission and loses sub-millisecond precision in float64 arithmetic.
MAX_ABS_TIME_S = 1e9

#: A reading's standard deviation (mm on the film): 1 nm … 1 mm.
SIGMA_READING_RANGE_MM = (1e-6, 1.0)
