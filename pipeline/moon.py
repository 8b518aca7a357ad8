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

#: Jones' mean radius from about 2000 features (km).
JONES_MEAN_RADIUS_KM = 1735.7
