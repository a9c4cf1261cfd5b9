"""``tracking.hungarian`` finds the optimum that scipy's ``linear_sum_assignment`` finds."""
import numpy as np
import pytest
from scipy.optimize import linear_sum_assignment

from thesislib.tracking import hungarian


def _check_optimal(cost):
    rows, cols = hungarian(cost)
    ref_rows, ref_cols = linear_sum_assignment(cost)
    assert len(rows) == min(cost.shape)
    assert len(set(rows.tolist())) == len(rows) and len(set(cols.tolist())) == len(cols)
    assert np.all(np.diff(rows) > 0), "rows are returned sorted"
    total, ref_total = cost[rows, cols].sum(), cost[ref_rows, ref_cols].sum()
    assert total == pytest.approx(ref_total, rel=1e-12, abs=1e-9)


@pytest.mark.parametrize("shape", [(1, 1), (1, 5), (5, 1), (4, 4), (7, 7), (3, 8), (9, 4), (30, 30), (25, 40)])
def test_random_matrices(shape):
    rng = np.random.default_rng(sum(shape))
    for _ in range(40):
        _check_optimal(rng.random(shape))


def test_ties_and_integers():
    rng = np.random.default_rng(1)
    for _ in range(300):
        shape = tuple(rng.integers(1, 8, 2))
        _check_optimal(rng.integers(0, 3, shape).astype(float))
    _check_optimal(np.zeros((5, 5)))
    _check_optimal(np.ones((3, 6)))


def test_large_and_negative_values():
    rng = np.random.default_rng(2)
    for _ in range(50):
        _check_optimal(rng.random((6, 9)) * 1e12)
        _check_optimal(rng.normal(size=(8, 5)) * 1e6 - 3e6)


def test_a_known_assignment():
    cost = np.array([[4, 1, 3], [2, 0, 5], [3, 2, 2]], dtype=float)
    rows, cols = hungarian(cost)
    assert cols.tolist() == [1, 0, 2] and cost[rows, cols].sum() == 5


def test_trace_reports_the_steps():
    steps = []
    hungarian(np.array([[4, 1, 3], [2, 0, 5], [3, 2, 2]]), trace=lambda step, *state: steps.append(step))
    assert steps[0].startswith("steps 1-3") and steps[-1].startswith("step 5")


def test_empty_and_bad_input():
    rows, cols = hungarian(np.zeros((0, 3)))
    assert rows.size == cols.size == 0
    with pytest.raises(ValueError, match="NaN or infinite"):
        hungarian(np.array([[1.0, np.nan]]))
    with pytest.raises(ValueError, match="NaN or infinite"):
        hungarian(np.array([[1.0, np.inf]]))
    with pytest.raises(ValueError, match="2-D"):
        hungarian(np.zeros(3))
