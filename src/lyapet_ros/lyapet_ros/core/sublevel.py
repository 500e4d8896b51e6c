"""The sublevel sets B(x*) = {x : V(x) <= V(x*)} of eq. (b), which the dwell machinery and
the assumption checks work on.

A set is described by its radius along each direction: for a unit vector d, the r >= 0 with
V(r d) = V(x*). With a quadratic V = x' P x that is sqrt(V(x*) / d'Pd) (a ball when P is a
multiple of the identity, an ellipsoid otherwise); for any other V it is found by bisection,
which needs V to grow along every ray from the origin (the sets are then star-shaped about
0, as sublevel sets of a CLF are near it). The module is ROS-free.
"""
from __future__ import annotations

import numpy as np
from scipy.special import ndtri

from lyapet_ros.core.designs import CLFDesign

__all__ = ["level_radius", "level_point", "unit_directions", "sobol_sample"]

_DOUBLINGS = 200          # a ray whose V stays below V(x*) past 2^200: unbounded set
_BISECTIONS = 64


def level_radius(design: CLFDesign, V_star: float, d: np.ndarray) -> np.ndarray:
    """The radius r(d) >= 0 of B(x*) along each unit direction: V(r(d) d) = V(x*).

    Parameters
    ----------
    design : CLFDesign
    V_star : float
        V(x*) >= 0.
    d : ndarray, shape (N, n)
        Unit directions.

    Raises
    ------
    ValueError
        When V stays below V(x*) along a ray (the sublevel set is unbounded).
    """
    d = np.atleast_2d(np.asarray(d, dtype=float))
    if V_star <= 0.0:
        return np.zeros(len(d))
    P = design.quadratic_form()
    if P is not None:
        return np.sqrt(V_star / np.einsum("ni,ij,nj->n", d, P, d))
    hi = np.ones(len(d))
    for _ in range(_DOUBLINGS):
        low = np.asarray(design.V(hi[:, None] * d)) < V_star
        if not low.any():
            break
        hi = np.where(low, 2.0 * hi, hi)
    else:
        raise ValueError(f"V stays below V(x*) = {V_star:.6g} along a ray: the sublevel set "
                         "B(x*) is unbounded")
    lo = np.zeros(len(d))
    for _ in range(_BISECTIONS):
        mid = 0.5 * (lo + hi)
        inside = np.asarray(design.V(mid[:, None] * d)) <= V_star
        lo, hi = np.where(inside, mid, lo), np.where(inside, hi, mid)
    return lo


def level_point(design: CLFDesign, V_star: float) -> np.ndarray:
    """A point x on the first axis with V(x) = V_star (the centre of the dwell tables)."""
    e1 = np.zeros(len(design.coord_names))
    e1[0] = 1.0
    return e1 * float(level_radius(design, V_star, e1[None, :])[0])


def unit_directions(z: np.ndarray) -> np.ndarray:
    """The rows of ``z`` scaled to unit length (a zero row stays zero)."""
    z = np.asarray(z, dtype=float)
    norm = np.linalg.norm(z, axis=1, keepdims=True)
    return np.divide(z, norm, out=np.zeros_like(z), where=norm > 0)


def sobol_sample(design: CLFDesign, V_star: float, interior: int = 4096,
                boundary: int = 1024, seed: int = 0) -> np.ndarray:
    """Points of B(x*) = {V <= V_star}: a scrambled Sobol design mapped into the set (a
    direction from n Gaussian coordinates, the radius fraction u^(1/n) from one more) and
    Sobol directions on its boundary. Counts are rounded up to powers of two."""
    from scipy.stats import qmc  # loaded by the check only (scipy.stats costs 0.5 s)
    n = len(design.coord_names)
    inner = qmc.Sobol(n + 1, scramble=True, seed=seed).random_base2(_log2(interior))
    edge = qmc.Sobol(n, scramble=True, seed=seed + 1).random_base2(_log2(boundary))
    eps = 1e-12
    d_in = unit_directions(ndtri(np.clip(inner[:, :n], eps, 1 - eps)))
    d_edge = unit_directions(ndtri(np.clip(edge, eps, 1 - eps)))
    s = inner[:, n:] ** (1.0 / n)
    r_in = level_radius(design, V_star, d_in)[:, None]
    r_edge = level_radius(design, V_star, d_edge)[:, None]
    return np.vstack([s * r_in * d_in, r_edge * d_edge])


def _log2(count: int) -> int:
    return max(1, int(np.ceil(np.log2(max(count, 2)))))
