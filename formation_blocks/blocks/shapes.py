"""Formation shapes: the desired relative positions r_rel,i of the vehicles (Section 5.2.2).

A shape is an (n, 3) float array: row i - 1 is r_rel,i of vehicle i, in metres,
in the virtual reference frame whose pose is xi^r = [x_c, y_c, z_c, alpha,
beta, gamma]. Vehicle i's desired position is then r_i^d = r_c + W_R_R r_rel,i,
(4.5). Every function here returns a validated, read-only array.

``line``    the thesis shape, (5.1)-(5.2), on the reference frame's y-axis (ERRATA E10)
``circle``  evenly spaced on a circle in the reference x-y plane
``grid``    a near-square grid in the reference x-y plane
``as_shape`` checks any user array (and pads (n, 2) arrays with z = 0)

:data:`SHAPES` maps each shape's name to its function, so scenario files can
name one.
"""

from __future__ import annotations

import math
from types import MappingProxyType

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["line", "circle", "grid", "as_shape", "SHAPES"]

_SAME_POSITION_TOL = 1e-9
"""Two vehicles closer than this [m] are at the same position."""


def _check_count(n) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise ValueError(f"n = {n!r}: the number of vehicles must be an integer >= 1")
    if n < 1:
        raise ValueError(f"n = {n}: a formation needs at least one vehicle (n >= 1)")
    return int(n)


def _check_length(value, what: str, positive: bool = True) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{what} = {value!r}: expected a number of metres") from None
    if not math.isfinite(value) or (positive and value <= 0):
        raise ValueError(f"{what} = {value!r}: must be {'positive and ' * positive}finite")
    return value


def as_shape(positions, n: int | None = None) -> np.ndarray:
    """Validate a formation shape and return it as a read-only (n, 3) float array.

    Parameters
    ----------
    positions : array_like, shape (n, 3) or (n, 2)
        Relative position r_rel,i of vehicle i in row i - 1 [m]. An (n, 2)
        array is a planar shape in the reference x-y plane: it is padded with
        z = 0.
    n : int, optional
        The number of vehicles the shape must have (e.g. the graph's ``n``).

    Returns
    -------
    ndarray, shape (n, 3)
        A read-only copy.

    Raises
    ------
    ValueError
        If the array is not (n, 3) or (n, 2), is empty, has a non-finite
        entry, puts two vehicles at the same position (closer than 1 nm), or
        has the wrong number of positions.

    Examples
    --------
    >>> as_shape([[0, -1], [0, 1]])
    array([[ 0., -1.,  0.],
           [ 0.,  1.,  0.]])
    """
    try:
        r = np.array(positions, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            "a shape must be an (n, 3) array of numbers: row i - 1 is vehicle i's "
            "position [m] in the reference frame"
        ) from None
    if r.ndim != 2 or r.shape[1] not in (2, 3):
        raise ValueError(
            f"a shape must be an (n, 3) array (or (n, 2) for a planar shape), got shape "
            f"{r.shape}: row i - 1 is vehicle i's position [m] in the reference frame"
        )
    if r.shape[0] == 0:
        raise ValueError("the shape has no positions: a formation needs at least one vehicle")
    if r.shape[1] == 2:
        r = np.column_stack([r, np.zeros(r.shape[0])])
    bad = np.flatnonzero(~np.isfinite(r).all(axis=1))
    if bad.size:
        k = int(bad[0]) + 1
        raise ValueError(f"position of vehicle {k} is {r[k - 1].tolist()}: must be finite")
    if n is not None:
        n = _check_count(n)
        if r.shape[0] != n:
            raise ValueError(
                f"shape has {r.shape[0]} position{'s' * (r.shape[0] != 1)} but the graph "
                f"has {n} vehicle{'s' * (n != 1)}"
            )
    if r.shape[0] > 1:  # pairs closer than the tolerance, from a k-d tree: no n^2 distances
        near = cKDTree(r).query_pairs(_SAME_POSITION_TOL, output_type="ndarray")
        near = near[np.linalg.norm(r[near[:, 0]] - r[near[:, 1]], axis=1) < _SAME_POSITION_TOL]
        if near.size:
            pairs = sorted((int(i) + 1, int(j) + 1) for i, j in np.sort(near, axis=1))
            listed = "; ".join(
                f"vehicles {i} and {j} are both at {r[i - 1].tolist()}" for i, j in pairs[:5]
            )
            more = f" (and {len(pairs) - 5} more pairs)" if len(pairs) > 5 else ""
            raise ValueError(f"{listed}{more}: every vehicle needs its own place in the formation")
    r.setflags(write=False)
    return r


def line(n: int, s_min: float = -2.0, s_max: float = 2.0) -> np.ndarray:
    """n vehicles evenly spaced on the reference frame's y-axis, (5.1)-(5.2).

    r_rel,i = x_l(s_min + (i - 1)(s_max - s_min)/(n - 1)) with x_l(s) = [0, s, 0]
    (ERRATA E10: the printed "v-axis" is the y-axis). The thesis uses
    s_min = -2 m, s_max = 2 m, n = 6. One vehicle sits at the origin, since
    (5.2) is undefined for n = 1.

    Parameters
    ----------
    n : int
        Number of vehicles (>= 1).
    s_min, s_max : float, optional
        Ends of the line [m], s_min < s_max.

    Returns
    -------
    ndarray, shape (n, 3)

    Examples
    --------
    >>> line(3)
    array([[ 0., -2.,  0.],
           [ 0.,  0.,  0.],
           [ 0.,  2.,  0.]])
    """
    n = _check_count(n)
    s_min = _check_length(s_min, "s_min", positive=False)
    s_max = _check_length(s_max, "s_max", positive=False)
    if not s_min < s_max:
        raise ValueError(f"line: s_min = {s_min} must be less than s_max = {s_max}")
    if n == 1:
        return as_shape(np.zeros((1, 3)))
    i = np.arange(1, n + 1)
    s = s_min + (i - 1) * (s_max - s_min) / (n - 1)  # (5.2)
    return as_shape(np.column_stack([np.zeros(n), s, np.zeros(n)]))  # (5.1) x_l(s)


def circle(n: int, radius: float = 2.0) -> np.ndarray:
    """n vehicles evenly spaced on a circle in the reference x-y plane.

    Vehicle i sits at angle 2 pi (i - 1)/n from the reference x-axis,
    counter-clockwise: r_rel,i = [R cos, R sin, 0]. One vehicle sits at
    (radius, 0, 0).

    Parameters
    ----------
    n : int
        Number of vehicles (>= 1).
    radius : float, optional
        Circle radius R [m], positive.

    Returns
    -------
    ndarray, shape (n, 3)
    """
    n = _check_count(n)
    radius = _check_length(radius, "radius")
    angle = 2 * np.pi * np.arange(n) / n
    return as_shape(np.column_stack([radius * np.cos(angle), radius * np.sin(angle), np.zeros(n)]))


def grid(n: int, spacing: float = 1.0, columns: int | None = None) -> np.ndarray:
    """n vehicles on a near-square grid in the reference x-y plane.

    The grid has ``columns`` columns across (along the reference y-axis,
    like :func:`line`) and ceil(n / columns) rows from front to back (along
    -x). Vehicles fill it row by row, vehicle 1 at the front left; when n is
    not a multiple of ``columns`` the last row is partly empty. The grid's
    bounding box is centred on the origin, so the largest and smallest offsets
    of (4.6) are symmetric in x and y.

    Parameters
    ----------
    n : int
        Number of vehicles (>= 1); need not be a perfect square.
    spacing : float, optional
        Distance between neighbouring rows and columns [m], positive.
    columns : int, optional
        Vehicles per row, 1..n; ceil(sqrt(n)) by default.

    Returns
    -------
    ndarray, shape (n, 3)

    Examples
    --------
    >>> grid(4, spacing=2.0)
    array([[ 1., -1.,  0.],
           [ 1.,  1.,  0.],
           [-1., -1.,  0.],
           [-1.,  1.,  0.]])
    """
    n = _check_count(n)
    spacing = _check_length(spacing, "spacing")
    if columns is None:
        columns = math.ceil(math.sqrt(n))
    if isinstance(columns, bool) or not isinstance(columns, int | np.integer):
        raise ValueError(f"columns = {columns!r}: must be an integer from 1 to n = {n}")
    if not 1 <= columns <= n:
        raise ValueError(f"columns = {columns}: must be from 1 to n = {n}")
    rows = math.ceil(n / columns)
    k = np.arange(n)
    row, col = k // columns, k % columns
    x = ((rows - 1) / 2 - row) * spacing
    y = (col - (columns - 1) / 2) * spacing
    return as_shape(np.column_stack([x, y, np.zeros(n)]))


SHAPES = MappingProxyType({"line": line, "circle": circle, "grid": grid})
"""Shape functions by name, ``SHAPES[name](n, **options)`` (read-only mapping)."""
