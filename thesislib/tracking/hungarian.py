"""The Hungarian (Kuhn–Munkres) algorithm, written to be read (thesis §3.1.3, the six steps).

The thesis associates detections with tracks by solving the assignment problem on a cost
matrix with the Hungarian method (Kuhn 1955; Munkres 1957). Its six steps map onto this
implementation as follows:

1. subtract each row's minimum (``_reduce``);
2. stop if an assignment of zeros exists (a starred zero in every row, ``_cover_starred_columns``);
3. subtract each column's minimum (``_reduce``);
4. cover all zeros with the fewest lines (stars, primes and covers, ``_prime_uncovered_zeros``;
   when a prime has no star in its row the starred set grows along an alternating path,
   ``_augment``);
5. if the number of lines equals the matrix order the stars are the optimal assignment;
6. otherwise subtract the smallest uncovered value from the uncovered rows and add it to the
   covered columns (``_shift_by_smallest_uncovered``) and go back to step 4.

A rectangular matrix is padded with zeros to a square one; assignments to padded rows or
columns are dropped, which leaves the optimum of the rectangular problem. The result has
the optimal total of ``scipy.optimize.linear_sum_assignment`` (which the tracker may call for
speed); where several assignments are optimal the two may pick different ones.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["hungarian", "format_step"]

Trace = Callable[[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


def _reduce(cost: np.ndarray) -> None:
    """Steps 1 and 3: every row, then every column, gets a zero at its minimum."""
    cost -= cost.min(axis=1, keepdims=True)
    cost -= cost.min(axis=0, keepdims=True)


def _star_independent_zeros(cost: np.ndarray, starred: np.ndarray) -> None:
    """Star a zero in each row whose column has no star yet (a first, greedy assignment)."""
    column_taken = np.zeros(cost.shape[1], dtype=bool)
    for r in range(cost.shape[0]):
        for c in np.flatnonzero((cost[r] == 0) & ~column_taken):
            starred[r, c] = True
            column_taken[c] = True
            break


def _cover_starred_columns(starred: np.ndarray, col_covered: np.ndarray) -> bool:
    """Step 2/5: cover the columns holding a star; True when every column is covered."""
    col_covered[:] = starred.any(axis=0)
    return bool(col_covered.all())


def _prime_uncovered_zeros(cost, starred, primed, row_covered, col_covered):
    """Step 4: prime uncovered zeros; a prime whose row holds a star covers that row and
    frees the star's column. Returns the position of a prime with no star in its row
    (an augmenting path starts there), or None when no uncovered zero is left."""
    while True:
        uncovered_zeros = np.argwhere((cost == 0) & ~row_covered[:, None] & ~col_covered[None, :])
        if len(uncovered_zeros) == 0:
            return None
        r, c = uncovered_zeros[0]
        primed[r, c] = True
        star_cols = np.flatnonzero(starred[r])
        if len(star_cols) == 0:
            return r, c
        row_covered[r] = True
        col_covered[star_cols[0]] = False


def _augment(start, starred, primed) -> None:
    """Alternate prime → star in its column → prime in that star's row ..., then swap:
    the path's stars lose their star and its primes gain one, one more assignment than before."""
    path = [start]
    while True:
        r_star = np.flatnonzero(starred[:, path[-1][1]])
        if len(r_star) == 0:
            break
        path.append((r_star[0], path[-1][1]))
        path.append((path[-1][0], np.flatnonzero(primed[path[-1][0]])[0]))
    for k, (r, c) in enumerate(path):
        starred[r, c] = k % 2 == 0


def _shift_by_smallest_uncovered(cost, row_covered, col_covered) -> None:
    """Step 6: create a new uncovered zero without destroying the covered ones."""
    smallest = cost[~row_covered][:, ~col_covered].min()
    cost[~row_covered] -= smallest
    cost[:, col_covered] += smallest


def format_step(step: str, cost: np.ndarray, starred: np.ndarray, row_covered: np.ndarray,
                col_covered: np.ndarray) -> str:
    """One ``trace`` call as text: the working matrix with starred zeros marked ``*`` and
    covered rows and columns marked ``x`` in the margins (pass it as ``trace`` via
    ``lambda *state: print(format_step(*state))``)."""
    lines = [step, ("    " + "".join(f"{'x' if c else '':>6} " for c in col_covered)).rstrip()]
    for r, row in enumerate(cost):
        cells = "".join(f"{v:6.1f}{'*' if starred[r, c] else ' '}" for c, v in enumerate(row))
        lines.append(f"  {'x' if row_covered[r] else ' '} {cells}")
    return "\n".join(lines)


def hungarian(cost, trace: Trace | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Solve the assignment problem: the rows/columns pairing of least total cost.

    Args:
        cost: ``[R, C]`` finite costs (any shape; a rectangular matrix assigns
            ``min(R, C)`` pairs).
        trace: optional ``trace(step, cost, starred, row_covered, col_covered)`` called after
            each step with copies of the working state, for printing the algorithm step by
            step (the tracking chapter does).

    Returns:
        ``(rows, cols)``: int arrays of the assigned pairs, sorted by row, as
        ``scipy.optimize.linear_sum_assignment`` returns them.

    Raises:
        ValueError: ``cost`` is not 2-D or holds NaN or infinite values (gate impossible
            pairs with a large finite cost instead).
    """
    cost = np.asarray(cost, dtype=np.float64)
    if cost.ndim != 2:
        raise ValueError(f"cost must be a 2-D matrix, got shape {cost.shape}")
    if not np.isfinite(cost).all():
        raise ValueError("cost holds NaN or infinite values; gate impossible pairs with a large finite cost")
    n_rows, n_cols = cost.shape
    if n_rows == 0 or n_cols == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    n = max(n_rows, n_cols)
    work = np.zeros((n, n))
    work[:n_rows, :n_cols] = cost - cost.min()  # a shift by a constant leaves the optimum unchanged
    starred = np.zeros((n, n), dtype=bool)
    primed = np.zeros((n, n), dtype=bool)
    row_covered = np.zeros(n, dtype=bool)
    col_covered = np.zeros(n, dtype=bool)

    def report(step):
        if trace is not None:
            trace(step, work[:n_rows, :n_cols].copy(), starred[:n_rows, :n_cols].copy(),
                  row_covered[:n_rows].copy(), col_covered[:n_cols].copy())

    _reduce(work)
    _star_independent_zeros(work, starred)
    report("steps 1-3: subtract row and column minima, star independent zeros")
    while not _cover_starred_columns(starred, col_covered):
        report("step 4: cover the columns of the starred zeros")
        while (start := _prime_uncovered_zeros(work, starred, primed, row_covered, col_covered)) is None:
            _shift_by_smallest_uncovered(work, row_covered, col_covered)
            report("step 6: subtract the smallest uncovered value, add it to covered columns")
        _augment(start, starred, primed)
        primed[:] = False
        row_covered[:] = False
        report("step 4: augmenting path found, one more zero assigned")
    report("step 5: every column covered, the stars are the optimal assignment")
    rows, cols = np.nonzero(starred[:n_rows, :n_cols])
    return rows.astype(np.int64), cols.astype(np.int64)
