"""Sampling the random graph of Section 5.2.1 and its minimum spanning tree, at scale.

G(n, p) is drawn by geometric skipping over the n(n-1)/2 pairs (no n x n
object), and the minimum spanning tree of the weighted sample is found from its
light edges alone when they span it. A sample of more than :data:`SPARSE_EDGES`
expected edges is not drawn at all: only its light edges are, a G(n, p t) sample
(:func:`sparse_tree`), so memory and time grow like n log n, not like p n^2.
:meth:`CommunicationGraph.erdos_renyi_tree
<formation_blocks.blocks.graph.CommunicationGraph.erdos_renyi_tree>` uses these;
``tests/test_graph.py`` checks them against the full procedure.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

SPARSE_EDGES = 4_000_000
"""Expected edges p n(n-1)/2 of G(n, p) past which only the light edges are drawn
(:func:`sparse_tree`; at p = 0.6, n > 3651). Up to it the whole sample is drawn, and
a seed gives the tree it gave before this limit existed."""


def _light_threshold(n: int, p: float) -> float:
    """The weight t below which a weighted G(n, p) sample's edges span it but for a
    chance of about n^-2 (they are a G(n, p t) sample); 1 takes every edge."""
    return min(1.0, (3.0 * math.log(max(n, 2)) + 10.0) / (p * max(n, 1)))


def _light_tree(n: int, rows, cols, weights) -> sp.coo_matrix | None:
    """The minimum spanning tree of the light edges given, or None if their weights
    tie or they do not connect the n vertices (then the whole graph decides)."""
    if np.unique(weights).size != weights.size:
        return None
    sub = sp.coo_matrix((weights, (rows, cols)), shape=(n, n))
    ncomp, _ = connected_components(sub, directed=False)
    return minimum_spanning_tree(sub).tocoo() if ncomp == 1 else None


def _minimum_spanning_tree(rows, cols, weights, n: int, p: float) -> sp.coo_matrix:
    """The minimum spanning tree of the weighted G(n, p) sample, from its light edges.

    With distinct weights the tree is unique, and it uses no edge heavier than
    a threshold t once the edges of weight <= t alone connect the graph (any
    heavier edge is then the heaviest of a cycle). Those edges are a G(n, p t)
    sample; t (:func:`_light_threshold`) is chosen so that it is connected but
    for a chance of about n^-2, and its sort is short: at n = 3000, 51 000
    edges instead of 2.7 million (0.4 s). Ties among them, or a disconnected
    light graph, take the whole graph, as before.
    """
    threshold = _light_threshold(n, p)
    if threshold < 1.0:
        light = weights <= threshold
        tree = _light_tree(n, rows[light], cols[light], weights[light])
        if tree is not None:
            return tree
    return minimum_spanning_tree(sp.coo_matrix((weights, (rows, cols)), shape=(n, n))).tocoo()


def _gnp_edges(n: int, p: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """The edges (i < j, 0-based) of one G(n, p) sample, drawn by geometric skipping."""
    return _pair_rows_cols(n, _gnp_pairs(n, p, rng))


def _gnp_pairs(n: int, p: float, rng: np.random.Generator) -> np.ndarray:
    """The present pairs of one G(n, p) sample, as increasing pair numbers.

    The n(n-1)/2 pairs in row order are pair 0, 1, ...; the gaps between present
    pairs are i.i.d. geometric(p), so the present pairs are drawn directly
    (expected p n(n-1)/2 draws); :func:`_pair_rows_cols` maps them back to (i, j).
    """
    total = n * (n - 1) // 2
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    if p >= 1.0:
        return np.arange(total, dtype=np.int64)
    expected = p * total
    chunks, last = [], -1
    while last < total - 1:  # nearly always one chunk: its size is the mean plus 4 sigma
        size = int(expected - (last + 1) * p + 4.0 * math.sqrt(expected) + 16)
        pos = rng.geometric(p, size=size).astype(np.int64, copy=False)
        np.cumsum(pos, out=pos)  # in place: 2.7 million pairs at n = 3000, 21 MB an array
        pos += last
        chunks.append(pos)
        last = int(pos[-1])
    index = chunks[0] if len(chunks) == 1 else np.concatenate(chunks)
    return index[: np.searchsorted(index, total)]  # increasing: the pairs < total lead


def _pair_rows_cols(n: int, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(i, j), i < j, 0-based, of pair numbers in row order (pair 0 is (0, 1))."""
    # row i starts at pair s(i) = i (2n - i - 1) / 2; invert, then fix rounding
    i = np.floor(((2 * n - 1) - np.sqrt((2 * n - 1) ** 2 - 8.0 * index)) / 2).astype(np.int64)
    start = i * (2 * n - i - 1) // 2
    over = start > index
    i[over] -= 1
    start = i * (2 * n - i - 1) // 2
    under = index - start >= n - 1 - i
    i[under] += 1
    start = i * (2 * n - i - 1) // 2
    return i, index - start + i + 1


def sparse_tree(
    n: int, p: float, rng: np.random.Generator, max_tries: int
) -> sp.coo_matrix | None:
    """The minimum spanning tree of Section 5.2.1, drawing only the edges it can use.

    Each pair is an edge of the weighted G(n, p) sample with weight in (a, b] with
    probability p (b - a), independently, its weight uniform there. The edges of
    weight <= t (:func:`_light_threshold`) are therefore a G(n, p t) sample with
    uniform weights in (0, t], drawn directly; when they connect the n vertices,
    every cut is crossed by one of them, so they hold the whole sample's minimum
    spanning tree, and no heavier edge need exist. Otherwise the band (t, 2t] is
    added, each pair not drawn yet being in it with probability p t / (1 - p t), and
    so on up to weight 1: the whole sample, which when still disconnected is drawn
    again (at most ``max_tries`` samples, as the full procedure). The tree has the
    full procedure's distribution; the draws differ, so a seed gives another tree
    than :meth:`~formation_blocks.blocks.graph.CommunicationGraph.erdos_renyi_tree`
    gives below :data:`SPARSE_EDGES`.

    Parameters
    ----------
    n : int
        Number of vertices.
    p : float
        Edge probability of the G(n, p) sample.
    rng : numpy.random.Generator
        Source of the draws.
    max_tries : int
        Samples drawn at most before giving up on a connected one.

    Returns
    -------
    scipy.sparse.coo_matrix or None
        The minimum spanning tree, weights kept; None when no sample was connected.
    """
    start = _light_threshold(n, p)
    for _ in range(max_tries):
        low, high = 0.0, start
        index = np.zeros(0, dtype=np.int64)
        weights = np.zeros(0)
        while True:
            q = p * (high - low) / (1.0 - p * low)  # a pair not drawn yet is in (low, high]
            band = _gnp_pairs(n, min(q, 1.0), rng)
            if index.size:  # pairs drawn in a lighter band are not drawn again
                at = np.minimum(np.searchsorted(index, band), index.size - 1)
                band = band[index[at] != band]
            w = high - (high - low) * rng.random(band.size)  # uniform in (low, high]
            order = np.argsort(np.concatenate([index, band]), kind="stable")
            index = np.concatenate([index, band])[order]
            weights = np.concatenate([weights, w])[order]
            graph = sp.coo_matrix((weights, _pair_rows_cols(n, index)), shape=(n, n))
            if connected_components(graph, directed=False)[0] == 1:
                return minimum_spanning_tree(graph).tocoo()
            if high >= 1.0:
                break  # the whole sample, disconnected: draw another
            low, high = high, min(1.0, 2.0 * high)
    return None
