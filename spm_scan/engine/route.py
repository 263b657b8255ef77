"""The order in which ``explore`` visits its candidates: an open tour from where the tip is.

The travel between features is path (time) like any other, so the visits are ordered to keep
it short: a nearest-neighbour tour from the start, then 2-opt (reverse any stretch of the tour
that shortens it) until no reversal helps, then Or-opt (move a run of one to three stops to
where it is cheapest) and 2-opt again.  The tour is *open*: it starts at the tip and ends at
its last stop (no return).  Exact for up to three stops; otherwise within a few per cent of
the optimum on uniform random points (the textbook figure for 2-opt + Or-opt), at
``O(n^2)`` per pass: a few milliseconds for a hundred stops.
"""

from __future__ import annotations

import math
from itertools import permutations

import numpy as np

from spm_scan.base.errors import ConfigError

__all__ = ["plan_route", "route_length_nm"]


def route_length_nm(
    start_nm: tuple[float, float], points_nm: np.ndarray, order: np.ndarray
) -> float:
    """Length of the open tour from ``start_nm`` through ``points_nm[order]``, nm."""
    p = np.vstack([np.asarray(start_nm, float)[None, :], np.asarray(points_nm, float)[order]])
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if p.shape[0] > 1 else 0.0


def _nearest_neighbour(d0: np.ndarray, d: np.ndarray) -> list[int]:
    n = d.shape[0]
    left = np.ones(n, dtype=bool)
    k = int(np.argmin(d0))
    tour = [k]
    left[k] = False
    for _ in range(n - 1):
        row = np.where(left, d[k], np.inf)
        k = int(np.argmin(row))
        tour.append(k)
        left[k] = False
    return tour


def _two_opt(tour: list[int], full: np.ndarray) -> tuple[list[int], bool]:
    """Reversals that shorten the open tour ``0 -> tour`` (node 0 is the start; ``full`` is the
    distance matrix over the start and the stops, stop ``k`` at index ``k + 1``)."""
    path = [0, *(k + 1 for k in tour)]
    n = len(path)
    tol = 1e-9 * (float(full.max()) + 1.0)
    changed = False
    improved = True
    while improved:
        improved = False
        for i in range(n - 2):
            a, b = path[i], path[i + 1]
            for j in range(i + 2, n):
                c = path[j]
                d_next = full[c, path[j + 1]] if j + 1 < n else 0.0
                after = full[b, path[j + 1]] if j + 1 < n else 0.0
                delta = full[a, c] + after - full[a, b] - d_next
                if delta < -tol:
                    path[i + 1 : j + 1] = path[i + 1 : j + 1][::-1]
                    b = path[i + 1]
                    improved = changed = True
    return [k - 1 for k in path[1:]], changed


def _or_opt(tour: list[int], full: np.ndarray) -> tuple[list[int], bool]:
    """Moves of a run of 1-3 stops (either way round) to the cheapest other place."""
    path = [0, *(k + 1 for k in tour)]
    tol = 1e-9 * (float(full.max()) + 1.0)
    changed = False
    improved = True
    while improved:
        improved = False
        n = len(path)
        for length in (1, 2, 3):
            for i in range(1, n - length + 1):
                seg = path[i : i + length]
                prev, nxt = path[i - 1], path[i + length] if i + length < n else None
                gain = full[prev, seg[0]] + (full[seg[-1], nxt] if nxt is not None else 0.0)
                gain -= full[prev, nxt] if nxt is not None else 0.0
                rest = path[:i] + path[i + length :]
                best, where, flip = tol, -1, False
                for k in range(len(rest)):
                    u, v = rest[k], rest[k + 1] if k + 1 < len(rest) else None
                    for rev in (False, True):
                        s0, s1 = (seg[-1], seg[0]) if rev else (seg[0], seg[-1])
                        cost = full[u, s0] + (full[s1, v] if v is not None else 0.0)
                        cost -= full[u, v] if v is not None else 0.0
                        if gain - cost > best:
                            best, where, flip = gain - cost, k, rev
                if where >= 0:
                    ins = seg[::-1] if flip else seg
                    path = rest[: where + 1] + ins + rest[where + 1 :]
                    improved = changed = True
                    break
            if improved:
                break
    return [k - 1 for k in path[1:]], changed


def plan_route(start_nm: tuple[float, float], points_nm: np.ndarray) -> np.ndarray:
    """The order in which to visit ``points_nm`` from ``start_nm`` (open tour, short).

    Parameters
    ----------
    start_nm : (float, float)
        Where the tip is, nm.
    points_nm : ndarray, shape (n, 2)
        The stops, nm.

    Returns
    -------
    ndarray of int, shape (n,)
        Indices into ``points_nm`` in visiting order.
    """
    p = np.asarray(points_nm, dtype=float).reshape(-1, 2)
    s = np.asarray(start_nm, dtype=float).reshape(2)
    if not (np.isfinite(p).all() and np.isfinite(s).all()):
        raise ConfigError("route: expected finite start and stop positions")
    n = p.shape[0]
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    allp = np.vstack([s[None, :], p])
    full = np.hypot(*(allp[:, None, :] - allp[None, :, :]).transpose(2, 0, 1))
    if n <= 3:  # every order
        best = min(
            permutations(range(n)),
            key=lambda o: route_length_nm((float(s[0]), float(s[1])), p, np.array(o)),
        )
        return np.array(best, dtype=np.int64)
    tour = _nearest_neighbour(full[0, 1:], full[1:, 1:])
    for _ in range(20):
        tour, a = _two_opt(tour, full)
        tour, b = _or_opt(tour, full)
        if not (a or b):
            break
    out = np.array(tour, dtype=np.int64)
    assert sorted(out.tolist()) == list(range(n))
    assert math.isfinite(route_length_nm((float(s[0]), float(s[1])), p, out))
    return out
