"""Light's (1972) class-A rule for contour charts, case by case (contour/accuracy.py)."""
import math

import numpy as np
import pytest

from contour.accuracy import CLASS_A_RATIO, accuracy_statement, class_a_interval_m


@pytest.mark.parametrize("sigma, interval", [(0.0, 0.0), (30.0, 100.0), (3.0, 10.0), (1e-9, 1e-9 / 0.3)])
def test_class_a_interval_is_sigma_over_0_3(sigma, interval):
    assert class_a_interval_m(sigma) == pytest.approx(interval, rel=1e-12, abs=0)


def test_class_a_interval_edge_values():
    assert class_a_interval_m(-0.0) == 0.0                 # −0 is a σ of zero
    assert math.isinf(class_a_interval_m(math.inf))
    assert math.isnan(class_a_interval_m(math.nan))
    assert math.isnan(class_a_interval_m(-1.0))            # a negative σ is no σ
    np.testing.assert_allclose(class_a_interval_m([3.0, 30.0]), [10.0, 100.0])
    assert CLASS_A_RATIO == 0.3


def test_statement_at_and_around_the_limit():
    assert "is class A" in accuracy_statement(30.0, 100.0)                # exactly at σ_h = 0.3 CI
    assert "is class A" in accuracy_statement(29.9, 100.0)
    s = accuracy_statement(30.1, 100.0)
    assert "not class A" in s and "≥ 101 m" in s                          # 100.3 m, rounded up
    assert "≥ 167 m" in accuracy_statement(50.0, 100.0)
    assert "unknown" in accuracy_statement(math.nan, 100.0)
