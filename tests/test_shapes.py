"""Formation shapes: the line (5.1)-(5.2), circle, grid and validation of user arrays."""

import numpy as np
import pytest
from scipy.spatial.distance import pdist

from formation_blocks.blocks.shapes import SHAPES, as_shape, circle, grid, line


def test_line_matches_5_2():
    r = line(6)
    n, s_min, s_max = 6, -2.0, 2.0
    expected = np.array(
        [[0.0, s_min + (i - 1) * (s_max - s_min) / (n - 1), 0.0] for i in range(1, n + 1)]
    )  # (5.2) with x_l(s) = [0, s, 0] (5.1), on the y-axis (ERRATA E10)
    np.testing.assert_array_equal(r, expected)
    np.testing.assert_allclose(r[:, 1], [-2.0, -1.2, -0.4, 0.4, 1.2, 2.0], rtol=0, atol=1e-15)
    assert r.shape == (6, 3) and r.dtype == float


def test_line_options_and_one_vehicle():
    np.testing.assert_array_equal(line(1), [[0.0, 0.0, 0.0]])
    np.testing.assert_array_equal(line(2, s_min=0.0, s_max=3.0), [[0, 0, 0], [0, 3, 0]])


@pytest.mark.parametrize("n", [1, 2, 3, 7, 12])
def test_circle(n):
    r = circle(n, radius=1.5)
    assert r.shape == (n, 3)
    np.testing.assert_allclose(np.linalg.norm(r[:, :2], axis=1), 1.5)
    np.testing.assert_array_equal(r[:, 2], 0)
    np.testing.assert_allclose(r[0], [1.5, 0, 0])
    if n > 1:
        # evenly spaced: neighbouring vehicles all the same distance apart
        gaps = np.linalg.norm(r - np.roll(r, -1, axis=0), axis=1)
        np.testing.assert_allclose(gaps, 2 * 1.5 * np.sin(np.pi / n))
        np.testing.assert_allclose(r.mean(axis=0), 0, atol=1e-12)


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6, 9, 10, 17])
def test_grid_is_centred_and_spaced(n):
    r = grid(n, spacing=1.5)
    assert r.shape == (n, 3)
    np.testing.assert_array_equal(r[:, 2], 0)
    # bounding box centred on the origin
    np.testing.assert_allclose(r.max(axis=0) + r.min(axis=0), 0, atol=1e-12)
    if n > 1:
        assert pdist(r).min() == pytest.approx(1.5)
    cols = int(np.ceil(np.sqrt(n)))
    assert len(np.unique(r[:, 1])) == min(cols, n)


def test_grid_layout():
    np.testing.assert_array_equal(
        grid(4, spacing=2.0), [[1, -1, 0], [1, 1, 0], [-1, -1, 0], [-1, 1, 0]]
    )
    r = grid(6, columns=3)
    assert len(np.unique(r[:, 0])) == 2 and len(np.unique(r[:, 1])) == 3
    np.testing.assert_array_equal(grid(3, columns=1)[:, 1], 0)  # one column: along x


@pytest.mark.parametrize("shape", [line(6), circle(5), grid(7), as_shape([[0, 0], [1, 0]])])
def test_shapes_are_read_only(shape):
    with pytest.raises(ValueError, match="read-only"):
        shape[0, 0] = 1.0


def test_as_shape_accepts_and_pads():
    user = [[0.0, 1.0, 2.0], [3.0, 4.0, 5.0]]
    r = as_shape(user, n=2)
    np.testing.assert_array_equal(r, user)
    user_array = np.array(user)
    r = as_shape(user_array)
    assert r is not user_array and user_array.flags.writeable  # a copy
    np.testing.assert_array_equal(as_shape([[1, 2], [3, 4]]), [[1, 2, 0], [3, 4, 0]])


def test_shape_presets_by_name():
    assert set(SHAPES) == {"line", "circle", "grid"}
    np.testing.assert_array_equal(SHAPES["line"](6), line(6))


@pytest.mark.parametrize(
    ("positions", "n", "message"),
    [
        (np.zeros(3), None, r"\(n, 3\) array .* got shape \(3,\)"),
        (np.zeros((2, 4)), None, r"got shape \(2, 4\)"),
        (np.zeros((0, 3)), None, "the shape has no positions"),
        ([[0, 0, 0], [0, np.nan, 0]], None, "position of vehicle 2 is .*nan.*: must be finite"),
        ([[0, 0, 0], [np.inf, 0, 0]], None, "position of vehicle 2 .* must be finite"),
        (
            [[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0], [0, 1, 0]],
            None,
            r"vehicles 2 and 5 are both at \[0.0, 1.0, 0.0\]: every vehicle needs its own place",
        ),
        (
            [[0, 0, 0], [0, 0, 0], [1, 1, 1], [1, 1, 1]],
            None,
            "vehicles 1 and 2 .*; vehicles 3 and 4",
        ),
        (line(5), 6, "shape has 5 positions but the graph has 6 vehicles"),
        ("abc", None, r"must be an \(n, 3\) array of numbers"),
    ],
)
def test_as_shape_rejects(positions, n, message):
    with pytest.raises(ValueError, match=message):
        as_shape(positions, n=n)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: line(0), "n = 0: a formation needs at least one vehicle"),
        (lambda: line(2.5), "n = 2.5: the number of vehicles must be an integer"),
        (lambda: line(4, s_min=1.0, s_max=1.0), "s_min = 1.0 must be less than s_max = 1.0"),
        (lambda: line(4, s_max=np.nan), "s_max = nan: must be finite"),
        (lambda: circle(3, radius=0.0), "radius = 0.0: must be positive and finite"),
        (lambda: grid(3, spacing=-1.0), "spacing = -1.0: must be positive"),
        (lambda: grid(3, columns=4), "columns = 4: must be from 1 to n = 3"),
        (lambda: grid(3, columns=0), "columns = 0: must be from 1 to n = 3"),
    ],
)
def test_constructors_reject(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_coincident_vehicles_are_found_as_all_pairs_would_find_them():
    """The refusal lists the pairs closer than the tolerance in row order, as a check of
    all n(n-1)/2 distances does, without holding them (a swarm of 10^5 would need 40 GB)."""
    from scipy.spatial.distance import pdist

    from formation_blocks.blocks.shapes import _SAME_POSITION_TOL, as_shape

    rng = np.random.default_rng(4)
    r = rng.uniform(-20, 20, (400, 3))
    r[17] = r[250] = r[3]  # 3, 17, 250 coincide
    r[399] = r[120]
    r[60] = r[59] + 0.4 * _SAME_POSITION_TOL  # closer than the tolerance
    r[61] = r[59] + 2.0 * _SAME_POSITION_TOL  # farther
    rows, cols = np.triu_indices(len(r), k=1)
    close = np.flatnonzero(pdist(r) < _SAME_POSITION_TOL)
    want = [(int(rows[c]) + 1, int(cols[c]) + 1) for c in close]
    assert want == [(4, 18), (4, 251), (18, 251), (60, 61), (121, 400)]
    with pytest.raises(ValueError) as err:
        as_shape(r)
    found = [tuple(int(v) for v in pair.split(" are ")[0].split()[1::2])
             for pair in str(err.value).split(": every")[0].split("; ")]  # fmt: skip
    assert found == want
