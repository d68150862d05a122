"""Independent reference: cablesus/run/tableau.py holds SciPy's DOP853 tableau exactly, bit for bit.

``cablesus.run.integrate`` reads the tableau from there (importing ``scipy.integrate`` would dominate a short
run's start-up), so SciPy's DOP853 stays a like-for-like reference only while these equal SciPy's.
"""

import numpy as np
import pytest

from cablesus.run import integrate, tableau

DOP853 = pytest.importorskip("scipy.integrate").DOP853

ARRAYS = ("A", "B", "C", "E3", "E5", "A_EXTRA", "C_EXTRA", "D")


def _bits(a) -> bytes:
    return np.ascontiguousarray(a, dtype=np.float64).tobytes()


@pytest.mark.parametrize("name", ARRAYS)
def test_array_equals_scipy_bitwise(name):
    ours, theirs = np.asarray(getattr(tableau, name), dtype=np.float64), np.asarray(getattr(DOP853, name))
    assert theirs.dtype == np.float64
    assert ours.shape == theirs.shape
    assert _bits(ours) == _bits(theirs)  # bitwise: also tells 0.0 from -0.0, which == would not


def test_scalars_equal_scipy():
    assert tableau.N_STAGES == DOP853.n_stages
    assert tableau.ORDER == DOP853.order
    assert tableau.ERROR_ESTIMATOR_ORDER == DOP853.error_estimator_order
    assert tableau.N_STAGES_EXTENDED == DOP853.A_EXTRA.shape[1]
    assert tableau.INTERPOLATOR_POWER - 3 == DOP853.D.shape[0]


def test_method_uses_the_tableau():
    """integrate.method('lie-dop853') hands the C driver these very arrays (and SciPy's error order)."""
    m = integrate.method("lie-dop853")
    for ours, name in ((m.A, "A"), (m.B, "B"), (m.C, "C"), (m.E3, "E3"), (m.E5, "E5"), (m.A_extra, "A_EXTRA"),
                       (m.D, "D")):
        assert ours.dtype == np.float64 and _bits(ours) == _bits(getattr(DOP853, name)), name
    assert m.error_order == DOP853.error_estimator_order and m.adaptive
