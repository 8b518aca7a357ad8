"""The one least-squares ray intersection (pipeline.geometry.rays): rays through a point meet there,
the projector is symmetric, idempotent and annuls its ray, and the direction's length is irrelevant."""
import numpy as np

from pipeline.geometry.rays import ray_normals


def test_rays_through_a_point_meet_there():
    rng = np.random.default_rng(3)
    X = np.array([1737.0, -12.0, 40.0])
    S = X + rng.normal(scale=60.0, size=(5, 3))
    P, PS = ray_normals((X - S) * rng.uniform(0.1, 10.0, (5, 1)), S)
    np.testing.assert_allclose(np.linalg.solve(P.sum(0), PS.sum(0)), X, atol=1e-9)   # km; cond ≈ 10
    d = (X - S) / np.linalg.norm(X - S, axis=1, keepdims=True)
    np.testing.assert_allclose(P, np.swapaxes(P, 1, 2), atol=1e-15)
    np.testing.assert_allclose(P @ P, P, atol=1e-15)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", P, d), 0.0, atol=1e-15)


def test_the_direction_is_not_changed():
    d = np.array([[0.0, 0.0, 2.0]])
    ray_normals(d, np.zeros((1, 3)))
    np.testing.assert_array_equal(d, [[0.0, 0.0, 2.0]])
