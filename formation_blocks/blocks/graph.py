"""The communication graph of the followers and their links to the virtual leader (Section 2.1).

A :class:`CommunicationGraph` holds the two things every consensus block needs:

``sparse_adjacency``
    A = [a_ij], the undirected follower adjacency of (2.1): n x n, symmetric,
    zero diagonal, non-negative weights (ERRATA C8: the consensus laws assume an
    undirected graph, although Section 5.2.1 calls the tree "directed"), stored
    as a ``scipy.sparse`` CSR matrix: a swarm of n vehicles costs O(n + edges),
    and the graph algorithms are :mod:`scipy.sparse.csgraph`'s. ``adjacency``
    (and ``degree``, ``laplacian``, ``extended_adjacency``) are dense n x n
    views for small graphs and teaching, built only when asked for.
``vl_links``
    b = [a_i(n+1)], the last column of the extended adjacency A_VL of (2.4):
    b_i > 0 means vehicle i hears the virtual leader (VL).

Vehicles are numbered 1..n wherever a user sees them (edge lists, VL links,
error messages); arrays are 0-indexed. Both arrays are read-only, so a graph can
be shared between blocks and used as a cache key.

Constructors: :meth:`CommunicationGraph.from_edges`,
:meth:`~CommunicationGraph.from_adjacency`, :meth:`~CommunicationGraph.from_networkx`
and :meth:`~CommunicationGraph.erdos_renyi_tree` (the random spanning tree of
Section 5.2.1). :data:`THESIS_TREE` is the tree of Figure 5.4 as fixed by ERRATA C8.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, shortest_path

from formation_blocks.blocks import random_graph

__all__ = ["CommunicationGraph", "THESIS_TREE"]

_SYMMETRY_TOL = 1e-12


def _readonly(array: np.ndarray) -> np.ndarray:
    array.setflags(write=False)
    return array


def _vehicle_list(numbers: Sequence[int]) -> str:
    """'vehicle 5' or 'vehicles 5, 6'."""
    numbers = [int(k) for k in numbers]
    if len(numbers) == 1:
        return f"vehicle {numbers[0]}"
    return "vehicles " + ", ".join(str(k) for k in numbers)


def _as_vehicle_number(value, n: int, what: str) -> int:
    """A 1-based vehicle number, checked against 1..n."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ValueError(
            f"{what}: {value!r} is not a vehicle number; vehicles are numbered 1..{n}"
        )
    value = int(value)
    if not 1 <= value <= n:
        raise ValueError(f"{what} names vehicle {value} but vehicles are numbered 1..{n}")
    return value


def _vl_vector(vl_links, n: int) -> np.ndarray:
    """The length-n VL weight vector b from vehicle numbers or weights.

    A numpy array is read as the weight vector itself; an int, or a list,
    tuple, set or range of ints, as the 1-based numbers of the vehicles that
    hear the VL (each with weight 1).
    """
    if isinstance(vl_links, np.ndarray):
        return np.array(vl_links, dtype=float).reshape(-1)
    if isinstance(vl_links, int | np.integer) and not isinstance(vl_links, bool):
        vl_links = (vl_links,)
    if not isinstance(vl_links, Iterable) or isinstance(vl_links, str):
        raise ValueError(
            f"vl_links = {vl_links!r}: give the 1-based numbers of the vehicles that hear "
            "the virtual leader, e.g. (1,), or a length-n numpy array of weights"
        )
    numbers = list(vl_links)
    b = np.zeros(n)
    for value in numbers:
        if isinstance(value, float | np.floating):
            raise ValueError(
                f"vl_links = {numbers!r}: vehicle numbers must be integers 1..{n}; "
                "pass a numpy array for a length-n weight vector"
            )
        k = _as_vehicle_number(value, n, "vl_links")
        if b[k - 1]:
            raise ValueError(f"vl_links lists vehicle {k} twice")
        b[k - 1] = 1.0
    return b


def _check_n(n) -> int:
    if isinstance(n, bool) or not isinstance(n, int | np.integer):
        raise ValueError(f"n = {n!r}: the number of vehicles must be an integer >= 1")
    if n < 1:
        raise ValueError(f"n = {n}: a graph needs at least one vehicle (n >= 1)")
    return int(n)


class CommunicationGraph:
    """Undirected follower graph plus virtual-leader links, Section 2.1.

    Build one with :meth:`from_edges`, :meth:`from_adjacency`,
    :meth:`from_networkx` or :meth:`erdos_renyi_tree`; the direct constructor
    takes the two arrays themselves.

    Parameters
    ----------
    adjacency : array_like or scipy.sparse matrix, shape (n, n)
        Follower adjacency A of (2.1): symmetric, zero diagonal, finite,
        non-negative; ``adjacency[i-1, j-1] > 0`` means vehicles i and j talk.
    vl_links : array_like, shape (n,)
        VL weights b: ``vl_links[i-1] > 0`` means vehicle i hears the virtual
        leader. (The class methods also accept a list of vehicle numbers.)

    Raises
    ------
    ValueError
        If the matrix is not square, not symmetric, has a self-loop, a
        negative or non-finite weight; if ``vl_links`` has the wrong length or
        bad weights; if no vehicle hears the VL; or if some vehicle cannot be
        reached from the VL through the graph.

    Examples
    --------
    >>> from formation_blocks.blocks.graph import CommunicationGraph
    >>> g = CommunicationGraph.from_edges(3, [(1, 2), (2, 3)], vl_links=(1,))
    >>> g.hops_from_leader()
    array([1, 2, 3])
    >>> g.laplacian
    array([[ 1., -1.,  0.],
           [-1.,  2., -1.],
           [ 0., -1.,  1.]])
    """

    vl_links: np.ndarray
    """VL link weights b (last column of A_VL in (2.4)), length n, read-only."""
    sparse_adjacency: sp.csr_matrix
    """Follower adjacency A, (2.1): n x n CSR, symmetric, zero diagonal, canonical
    (sorted indices, no explicit zeros); its arrays are read-only."""

    def __init__(self, adjacency, vl_links) -> None:
        A, b = _validated(adjacency, vl_links)
        object.__setattr__(self, "sparse_adjacency", A)
        object.__setattr__(self, "vl_links", b)

    def __setattr__(self, name, value) -> None:
        raise AttributeError(f"CommunicationGraph is immutable: cannot set {name!r}")

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_edges(
        cls,
        n: int,
        edges: Iterable[Sequence[float]],
        vl_links=(1,),
    ) -> CommunicationGraph:
        """A graph from a list of undirected 1-based edges.

        Parameters
        ----------
        n : int
            Number of vehicles (>= 1).
        edges : iterable of (i, j) or (i, j, weight)
            Undirected edges between vehicles i and j (1-based); the weight is
            1 unless given, and must be positive. Each pair may appear once.
        vl_links : int, sequence of int, or ndarray, optional
            1-based numbers of the vehicles that hear the VL (default vehicle
            1), or a length-n numpy array of weights.

        Returns
        -------
        CommunicationGraph
        """
        n = _check_n(n)
        seen: set[tuple[int, int]] = set()
        rows, cols, weights = [], [], []
        for edge in edges:
            edge = tuple(edge)
            if len(edge) not in (2, 3):
                raise ValueError(
                    f"edge {edge!r}: give an edge as (i, j) or (i, j, weight) with "
                    f"vehicle numbers 1..{n}"
                )
            i = _as_vehicle_number(edge[0], n, f"edge {edge!r}")
            j = _as_vehicle_number(edge[1], n, f"edge {edge!r}")
            weight = float(edge[2]) if len(edge) == 3 else 1.0
            if i == j:
                raise ValueError(
                    f"edge {edge!r} is a self-loop at vehicle {i}: self-edges are not "
                    "allowed (Section 2.1)"
                )
            if weight == 0:
                raise ValueError(f"edge {edge!r} has weight 0: omit the edge instead")
            if (min(i, j), max(i, j)) in seen:
                raise ValueError(f"edge ({i}, {j}) is listed twice")
            seen.add((min(i, j), max(i, j)))
            rows += [i - 1, j - 1]
            cols += [j - 1, i - 1]
            weights += [weight, weight]
        A = sp.csr_matrix((weights, (rows, cols)), shape=(n, n))
        return cls(A, _vl_vector(vl_links, n))

    @classmethod
    def from_adjacency(cls, adjacency, vl_links=(1,)) -> CommunicationGraph:
        """A graph from its follower adjacency matrix.

        Parameters
        ----------
        adjacency : array_like or scipy.sparse matrix, shape (n, n)
            Symmetric, zero diagonal, non-negative (2.1).
        vl_links : int, sequence of int, or ndarray, optional
            1-based numbers of the vehicles that hear the VL (default vehicle
            1), or a length-n numpy array of weights.

        Returns
        -------
        CommunicationGraph
        """
        shape = np.shape(adjacency) if not sp.issparse(adjacency) else adjacency.shape
        if len(shape) == 2 and shape[0] == shape[1] and shape[0] >= 1:
            vl_links = _vl_vector(vl_links, shape[0])
        return cls(adjacency, vl_links)  # a bad matrix is reported by the validator

    @classmethod
    def from_networkx(cls, graph, vl_links=(1,)) -> CommunicationGraph:
        """A graph from an undirected ``networkx.Graph``.

        The nodes are sorted and numbered 1..n in that order; ``vl_links``
        uses these numbers. Edge attribute ``weight`` is the weight (default 1).

        Parameters
        ----------
        graph : networkx.Graph
            Undirected, no self-loops, at least one node.
        vl_links : int, sequence of int, or ndarray, optional
            As in :meth:`from_edges`, in the 1..n numbering of the sorted nodes.

        Returns
        -------
        CommunicationGraph
        """
        if graph.is_directed():
            raise ValueError(
                "the networkx graph is directed, but the consensus laws need an undirected "
                "graph (ERRATA C8): pass graph.to_undirected()"
            )
        if graph.is_multigraph():
            raise ValueError("a networkx MultiGraph has parallel edges: pass nx.Graph(graph)")
        try:
            nodes = sorted(graph.nodes)
        except TypeError as exc:
            raise ValueError(
                f"the networkx graph's nodes cannot be sorted ({exc}): relabel them, e.g. "
                "with nx.convert_node_labels_to_integers"
            ) from None
        n = _check_n(len(nodes))
        number = {node: k for k, node in enumerate(nodes)}
        rows, cols, weights = [], [], []
        for u, v, weight in graph.edges(data="weight", default=1.0):
            rows += [number[u], number[v]]
            cols += [number[v], number[u]]
            weights += [weight, weight]
        A = sp.csr_matrix((weights, (rows, cols)), shape=(n, n))
        return cls(A, _vl_vector(vl_links, n))

    @classmethod
    def erdos_renyi_tree(
        cls,
        n: int,
        p: float = 0.6,
        rng: np.random.Generator | int | None = None,
        vl_links=(1,),
        max_tries: int = 1000,
    ) -> CommunicationGraph:
        """A random spanning tree, the procedure of Section 5.2.1.

        1. Sample an Erdős–Rényi graph G(n, p): each of the n(n-1)/2 possible
           edges is present independently with probability ``p`` (60 % in the
           thesis). The present edges are drawn directly, by geometric skips
           between them (Batagelj and Brandes, 2005), so a sample costs time
           and memory in proportion to its edges, not to n(n-1)/2. While the
           sample is disconnected, draw a new one, up to ``max_tries`` times.
        2. The ER graph is unweighted, so every spanning tree of it is
           "minimum". To make the choice random but reproducible, draw i.i.d.
           uniform weights for its edges from the same ``rng`` and take the
           minimum spanning tree of those
           (:func:`scipy.sparse.csgraph.minimum_spanning_tree`). The tree is
           that of the light edges once they connect the graph (which then
           proves the sample connected without a search over all its edges);
           the tree, and the generator's state after it, are those of the
           full procedure, bit for bit. A sample of more than
           :data:`~formation_blocks.blocks.random_graph.SPARSE_EDGES` expected
           edges (n > 3651 at p = 0.6) is never drawn whole: only its edges up
           to the light weight are (a G(n, p t) sample, ``random_graph.sparse_tree``),
           the same distribution of trees from other draws, in memory and time
           growing like n log n.
        3. The result has unit weights on the n - 1 tree edges.

        Parameters
        ----------
        n : int
            Number of vehicles (>= 1).
        p : float, optional
            Edge probability, 0 < p <= 1 (0.6 in the thesis).
        rng : numpy.random.Generator or int, optional
            Random generator or seed; the same seed gives the same tree.
        vl_links : int, sequence of int, or ndarray, optional
            VL links, as in :meth:`from_edges` (default vehicle 1).
        max_tries : int, optional
            How many ER graphs to draw before giving up.

        Returns
        -------
        CommunicationGraph

        Raises
        ------
        ValueError
            If ``p`` is not in (0, 1], or no connected sample was drawn in
            ``max_tries`` tries (increase ``p`` or ``max_tries``).
        """
        n = _check_n(n)
        if isinstance(p, bool) or not isinstance(p, int | float | np.number) or not 0 < p <= 1:
            raise ValueError(f"p = {p!r}: the edge probability must lie in (0, 1]")
        if isinstance(max_tries, bool) or not isinstance(max_tries, int) or max_tries < 1:
            raise ValueError(f"max_tries = {max_tries!r}: must be an integer >= 1")
        rng = np.random.default_rng(rng)
        p = float(p)
        threshold = random_graph._light_threshold(n, p)
        sparse = threshold < 1.0 and p * n * (n - 1) / 2 > random_graph.SPARSE_EDGES
        tree = random_graph.sparse_tree(n, p, rng, max_tries) if sparse else None
        for _ in range(0 if sparse else max_tries):
            index = random_graph._gnp_pairs(n, p, rng)  # G(n, p), as pair numbers
            if threshold < 1.0:  # light edges that span: the sample is connected, no full check
                before = rng.bit_generator.state
                weights = rng.random(index.size)  # the draws the full path makes next ...
                np.subtract(1.0, weights, out=weights)  # ... as 1 - u, in place
                light = weights <= threshold
                tree = random_graph._light_tree(
                    n, *random_graph._pair_rows_cols(n, index[light]), weights[light]
                )
                if tree is not None:
                    break
                rng.bit_generator.state = before  # the full path: connectivity, then weights
            rows, cols = random_graph._pair_rows_cols(n, index)
            er = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
            ncomp, _labels = connected_components(er, directed=False)
            if ncomp == 1:
                # uniform weights in (0, 1]: csgraph reads a zero weight as a missing edge
                weights = 1.0 - rng.random(er.nnz)
                tree = random_graph._minimum_spanning_tree(er.row, er.col, weights, n, p)
                break
        if tree is None:
            raise ValueError(
                f"no connected Erdős–Rényi graph G({n}, {p}) in {max_tries} tries: "
                "increase p or max_tries"
            )
        ones = np.ones(2 * tree.nnz)
        A = sp.csr_matrix(
            (ones, (np.r_[tree.row, tree.col], np.r_[tree.col, tree.row])), shape=(n, n)
        )
        return cls(A, _vl_vector(vl_links, n))

    # ------------------------------------------------------------------ matrices (2.1)-(2.4)

    @property
    def n(self) -> int:
        """Number of vehicles (followers)."""
        return self.sparse_adjacency.shape[0]

    @cached_property
    def adjacency(self) -> np.ndarray:
        """Follower adjacency A, (2.1), as a dense n x n array (read-only).

        For small graphs and teaching; the library itself uses
        :attr:`sparse_adjacency`, which stays small for a swarm.
        """
        return _readonly(self.sparse_adjacency.toarray())

    @cached_property
    def degree(self) -> np.ndarray:
        """Degree matrix D, (2.3): diag of the row sums of A (n x n, dense, read-only)."""
        return _readonly(np.diag(self._row_sums))

    @cached_property
    def laplacian(self) -> np.ndarray:
        """Graph Laplacian L = D - A, (2.2) (n x n, dense, read-only)."""
        return _readonly(self.degree - self.adjacency)

    @cached_property
    def extended_adjacency(self) -> np.ndarray:
        """Extended adjacency A_VL, (2.4): the VL is the last node, index n (dense).

        ``A_VL[:n, :n] = A``, ``A_VL[:n, n] = A_VL[n, :n] = b``, ``A_VL[n, n] = 0``.
        """
        return _readonly(self._sparse_extended.toarray())

    @cached_property
    def _sparse_extended(self) -> sp.csr_matrix:
        b = sp.csr_matrix(self.vl_links.reshape(-1, 1))
        return sp.bmat([[self.sparse_adjacency, b], [b.T, None]], format="csr")

    @cached_property
    def _row_sums(self) -> np.ndarray:
        return np.asarray(self.sparse_adjacency.sum(axis=1)).reshape(-1)

    @cached_property
    def eta(self) -> np.ndarray:
        """eta_i, the i-th row sum of A_VL for the followers, (4.4): A 1 + b (read-only).

        Every entry is positive, because every vehicle is reachable from the VL.
        """
        return _readonly(self._row_sums + self.vl_links)

    # ------------------------------------------------------------------ structure

    @property
    def edges(self) -> list[tuple[int, int]]:
        """The undirected edges as 1-based pairs (i, j), i < j, in row order."""
        upper = sp.triu(self.sparse_adjacency, k=1).tocsr()  # canonical: row order
        rows = np.repeat(np.arange(self.n), np.diff(upper.indptr))
        return [(int(i) + 1, int(j) + 1) for i, j in zip(rows, upper.indices, strict=True)]

    @property
    def leaders(self) -> list[int]:
        """1-based numbers of the vehicles that hear the virtual leader."""
        return [int(k) + 1 for k in np.flatnonzero(self.vl_links)]

    def neighbors(self, i: int) -> list[int]:
        """1-based numbers of the follower neighbours of vehicle ``i`` (1-based).

        The virtual leader is not listed; see :attr:`vl_links`.

        Parameters
        ----------
        i : int
            Vehicle number, 1..n.

        Returns
        -------
        list of int
        """
        i = _as_vehicle_number(i, self.n, "neighbors()")
        A = self.sparse_adjacency
        return [int(j) + 1 for j in A.indices[A.indptr[i - 1] : A.indptr[i]]]

    def hops_from_leader(self) -> np.ndarray:
        """Hop distance of each vehicle from the virtual leader (int array, length n).

        A vehicle that hears the VL has 1; its neighbours that do not, 2; and
        so on. Vehicle i has ``hops[i-1] - 1`` vehicles between it and the VL.

        Returns
        -------
        numpy.ndarray
        """
        return self._hops.copy()

    @cached_property
    def _hops(self) -> np.ndarray:
        return _readonly(_hops_from_leader(self.sparse_adjacency, self.vl_links))

    @cached_property
    def diameter(self) -> int | float:
        """Diameter of the follower graph in hops (VL excluded).

        The longest shortest path between two vehicles; 0 for one vehicle, and
        ``math.inf`` if the follower graph is disconnected (allowed when each
        part hears the VL). A tree takes two breadth-first sweeps; any other
        graph, breadth-first searches from every vehicle in blocks of
        :data:`_DIAMETER_BLOCK` sources (never an n x n array).
        """
        A = self.sparse_adjacency
        if connected_components(A, directed=False)[0] > 1:
            return math.inf
        if A.nnz == 2 * (self.n - 1):  # a tree: the farthest vertex from any vertex is an end
            far = int(np.argmax(_bfs_hops(A, 0)))
            return int(_bfs_hops(A, far).max())
        longest = 0
        for start in range(0, self.n, _DIAMETER_BLOCK):
            block = np.arange(start, min(start + _DIAMETER_BLOCK, self.n))
            dist = shortest_path(A, directed=False, unweighted=True, indices=block)
            longest = max(longest, int(dist.max()))
        return longest

    def is_tree(self) -> bool:
        """True if the follower graph is a tree (connected, n - 1 edges)."""
        return len(self.edges) == self.n - 1 and self.diameter != math.inf

    # ------------------------------------------------------------------ conversion and display

    def to_networkx(self, include_leader: bool = False):
        """The graph as a ``networkx.Graph`` with nodes 1..n and edge ``weight``.

        Parameters
        ----------
        include_leader : bool, optional
            Also add a node ``"VL"`` with an edge to each vehicle that hears it.
        """
        import networkx as nx

        graph = nx.Graph()
        graph.add_nodes_from(range(1, self.n + 1))
        for i, j in self.edges:
            graph.add_edge(i, j, weight=float(self.sparse_adjacency[i - 1, j - 1]))
        if include_leader:
            graph.add_node("VL")
            for k in self.leaders:
                graph.add_edge("VL", k, weight=float(self.vl_links[k - 1]))
        return graph

    def plot(self, ax=None, title: str | None = None):
        """Draw the graph with the virtual leader on top, vehicles layered by hop distance.

        Follower edges are solid, VL links dashed (compare Figure 5.4).

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Axes to draw in; a new figure if omitted.
        title : str, optional
            Axes title; a description of the graph by default.

        Returns
        -------
        matplotlib.axes.Axes
        """
        import matplotlib.pyplot as plt
        import networkx as nx

        if ax is None:
            _fig, ax = plt.subplots(figsize=(6, 4.5))
        graph = self.to_networkx(include_leader=True)
        pos = self._layered_layout(graph)
        followers = list(range(1, self.n + 1))
        vl_edges = [(u, v) for u, v in graph.edges if "VL" in (u, v)]
        follower_edges = [(u, v) for u, v in graph.edges if "VL" not in (u, v)]
        nx.draw_networkx_edges(graph, pos, edgelist=follower_edges, ax=ax, width=1.8)
        nx.draw_networkx_edges(
            graph, pos, edgelist=vl_edges, ax=ax, width=1.5, style="dashed", edge_color="C3"
        )
        nx.draw_networkx_nodes(
            graph, pos, nodelist=followers, ax=ax, node_color="C0", node_size=600
        )
        nx.draw_networkx_nodes(
            graph, pos, nodelist=["VL"], ax=ax, node_color="C3", node_size=800, node_shape="s"
        )
        nx.draw_networkx_labels(graph, pos, ax=ax, font_color="white", font_weight="bold")
        ax.set_title(
            title
            or f"Communication graph: {self.n} vehicles, VL linked to "
            + ", ".join(str(k) for k in self.leaders)
        )
        ax.plot([], [], "-", color="k", label="follower link")
        ax.plot([], [], "--", color="C3", label="virtual-leader link")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2, fontsize="small")
        ax.set_axis_off()
        ax.margins(0.12)
        return ax

    def _layered_layout(self, graph) -> dict:
        """VL on top, one row per hop distance; within a row, order by the
        mean position of the neighbours one row up (no crossings for a tree)."""
        layers: dict[int, list[int]] = {}
        for k, hop in enumerate(self._hops):
            layers.setdefault(int(hop), []).append(k + 1)
        width = max(len(nodes) for nodes in layers.values())
        pos = {"VL": (0.0, 0.0)}
        for level in sorted(layers):
            nodes = sorted(
                layers[level],
                key=lambda v: (np.mean([pos[u][0] for u in graph.neighbors(v) if u in pos]), v),
            )
            spread = (width - 1) / max(len(nodes) - 1, 1) if len(nodes) > 1 else 0.0
            spread = min(spread, 1.5)
            for j, v in enumerate(nodes):
                pos[v] = ((j - (len(nodes) - 1) / 2) * spread, -float(level))
        return pos

    def __repr__(self) -> str:
        A, b = self.sparse_adjacency, self.vl_links
        weighted = {float(A[i - 1, j - 1]) for i, j in self.edges} - {1.0}
        if weighted:
            edges = [(i, j, float(A[i - 1, j - 1])) for i, j in self.edges]
        else:
            edges = self.edges
        if set(b[b > 0].tolist()) <= {1.0}:
            vl = repr(tuple(self.leaders))
        else:
            vl = "np.array(" + repr(b.tolist()) + ")"
        return f"CommunicationGraph(n={self.n}, edges={edges!r}, vl_links={vl})"

    def __eq__(self, other) -> bool:
        if not isinstance(other, CommunicationGraph):
            return NotImplemented
        A, B = self.sparse_adjacency, other.sparse_adjacency
        return (
            A.shape == B.shape
            and np.array_equal(A.indptr, B.indptr)
            and np.array_equal(A.indices, B.indices)
            and np.array_equal(A.data, B.data)
            and np.array_equal(self.vl_links, other.vl_links)
        )

    def __hash__(self) -> int:
        A = self.sparse_adjacency
        return hash((self.n, A.indices.tobytes(), A.data.tobytes(), self.vl_links.tobytes()))

    def __reduce__(self):
        return (type(self), (self.sparse_adjacency, self.vl_links))


_DIAMETER_BLOCK = 256
"""Sources per block of breadth-first searches in :attr:`CommunicationGraph.diameter`."""


def _bfs_hops(adjacency: sp.csr_matrix, source: int) -> np.ndarray:
    """Hops from ``source`` to every vertex (-1 if unreachable), one breadth-first search."""
    dist = shortest_path(adjacency, directed=False, unweighted=True, indices=[source])[0]
    return np.where(np.isfinite(dist), dist, -1).astype(int)


def _hops_from_leader(adjacency: sp.csr_matrix, vl_links: np.ndarray) -> np.ndarray:
    """Hops from the virtual leader: BFS from node n of A_VL (2.4); -1 if unreachable."""
    n = adjacency.shape[0]
    b = sp.csr_matrix((vl_links > 0).astype(float).reshape(-1, 1))
    extended = sp.bmat([[adjacency, b], [b.T, None]], format="csr")
    return _bfs_hops(extended, n)[:n]


def _validated(adjacency, vl_links) -> tuple[np.ndarray, np.ndarray]:
    """Check a follower adjacency and VL weights; return read-only float copies.

    The one place where a graph is validated; every constructor ends here.
    """
    if sp.issparse(adjacency):
        A = sp.csr_matrix(adjacency, dtype=float, copy=True)
    else:
        try:
            dense = np.array(adjacency, dtype=float)
        except (TypeError, ValueError):
            raise ValueError(
                f"adjacency must be an n x n matrix of numbers, got {adjacency!r}"
            ) from None
        if dense.ndim != 2 or dense.shape[0] != dense.shape[1]:
            raise ValueError(f"adjacency must be a square n x n matrix, got shape {dense.shape}")
        A = sp.csr_matrix(dense)
    if A.shape[0] != A.shape[1]:
        raise ValueError(f"adjacency must be a square n x n matrix, got shape {A.shape}")
    n = A.shape[0]
    if n < 1:
        raise ValueError("adjacency is empty: a graph needs at least one vehicle (n >= 1)")
    A.sum_duplicates()
    A.eliminate_zeros()
    A.sort_indices()
    entries = A.tocoo()  # row-major: the first bad entry is the one a reader finds first
    i0, j0, a = entries.row, entries.col, entries.data

    def first(mask) -> tuple[int, int, float]:
        k = int(np.flatnonzero(mask)[0])
        return int(i0[k]) + 1, int(j0[k]) + 1, float(a[k])

    if not np.isfinite(a).all():
        i, j, value = first(~np.isfinite(a))
        raise ValueError(
            f"adjacency[{i}, {j}] (vehicles {i}, {j}) is {value}: weights must be finite numbers"
        )
    if (i0 == j0).any():
        i, _, value = first(i0 == j0)
        raise ValueError(
            f"self-loop at vehicle {i} (adjacency[{i}, {i}] = {value:g}): "
            "the diagonal must be zero (Section 2.1)"
        )
    transpose = np.asarray(A.T.tocsr()[i0, j0]).reshape(-1)  # a_ji for every stored a_ij
    asym = np.abs(a - transpose) > _SYMMETRY_TOL * np.maximum(1.0, np.abs(a))
    if asym.any():
        i, j, value = first(asym)
        raise ValueError(
            f"adjacency is not symmetric: a[{i}, {j}] = {value:g} but "
            f"a[{j}, {i}] = {float(A[j - 1, i - 1]):g}; the consensus laws need an undirected "
            "graph (ERRATA C8)"
        )
    A = ((A + A.T) * 0.5).tocsr()
    A.sort_indices()
    if (A.data < 0).any():
        entries = A.tocoo()
        k = int(np.flatnonzero(entries.data < 0)[0])
        i, j = int(entries.row[k]) + 1, int(entries.col[k]) + 1
        raise ValueError(
            f"negative weight {entries.data[k]:g} on edge ({i}, {j}): weights must be >= 0"
        )

    try:
        b = np.array(vl_links, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(
            f"vl_links must be a length-{n} vector of weights, got {vl_links!r}"
        ) from None
    if b.size != n:
        raise ValueError(
            f"vl_links has {b.size} {'entry' if b.size == 1 else 'entries'} but the graph "
            f"has {n} vehicles: pass a length-{n} numpy array of weights, or give vehicle "
            "numbers as a list to a class method, e.g. vl_links=[1]"
        )
    bad = np.flatnonzero(~np.isfinite(b) | (b < 0))
    if bad.size:
        k = int(bad[0]) + 1
        raise ValueError(
            f"vl_links weight of vehicle {k} is {b[k - 1]}: VL weights must be finite and >= 0"
        )
    if not (b > 0).any():
        raise ValueError(
            "no vehicle is linked to the virtual leader: give at least one VL link "
            "(vl_links=(1,) links vehicle 1)"
        )
    hops = _hops_from_leader(A, b)
    unreachable = np.flatnonzero(hops < 0) + 1
    if unreachable.size:
        verb = "is" if unreachable.size == 1 else "are"
        raise ValueError(
            f"{_vehicle_list(unreachable)} {verb} not reachable from the virtual leader: "
            "add an edge or a VL link"
        )
    for array in (A.data, A.indices, A.indptr):
        array.setflags(write=False)
    return A, _readonly(b)


THESIS_TREE = CommunicationGraph.from_edges(
    6, [(1, 2), (1, 3), (3, 4), (4, 5), (2, 6)], vl_links=(1,)
)
"""The thesis tree of Figure 5.4 as fixed by ERRATA C8.

Undirected edges 1-2, 1-3, 3-4, 4-5, 2-6; the VL is linked to vehicle 1 only,
so vehicle 5 has three vehicles between it and the VL (Section 5.3).
"""
