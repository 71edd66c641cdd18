"""The communication graph of the followers and their links to the virtual leader (Section 2.1).

A :class:`CommunicationGraph` holds the two things every consensus block needs:

``adjacency``
    A = [a_ij], the undirected follower adjacency of (2.1): n x n, symmetric,
    zero diagonal, non-negative weights (ERRATA C8: the consensus laws assume an
    undirected graph, although Section 5.2.1 calls the tree "directed").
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
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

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


@dataclass(frozen=True, eq=False)
class CommunicationGraph:
    """Undirected follower graph plus virtual-leader links, Section 2.1.

    Build one with :meth:`from_edges`, :meth:`from_adjacency`,
    :meth:`from_networkx` or :meth:`erdos_renyi_tree`; the direct constructor
    takes the two arrays themselves.

    Parameters
    ----------
    adjacency : array_like, shape (n, n)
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
    >>> from formation_blocks.graph import CommunicationGraph
    >>> g = CommunicationGraph.from_edges(3, [(1, 2), (2, 3)], vl_links=(1,))
    >>> g.hops_from_leader()
    array([1, 2, 3])
    >>> g.laplacian
    array([[ 1., -1.,  0.],
           [-1.,  2., -1.],
           [ 0., -1.,  1.]])
    """

    adjacency: np.ndarray
    """Follower adjacency A, (2.1): n x n, symmetric, zero diagonal, read-only."""
    vl_links: np.ndarray
    """VL link weights b (last column of A_VL in (2.4)), length n, read-only."""

    def __post_init__(self) -> None:
        adjacency, vl_links = _validated(self.adjacency, self.vl_links)
        object.__setattr__(self, "adjacency", adjacency)
        object.__setattr__(self, "vl_links", vl_links)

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
        A = np.zeros((n, n))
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
            if A[i - 1, j - 1] != 0:
                raise ValueError(f"edge ({i}, {j}) is listed twice")
            A[i - 1, j - 1] = A[j - 1, i - 1] = weight
        return cls(A, _vl_vector(vl_links, n))

    @classmethod
    def from_adjacency(cls, adjacency, vl_links=(1,)) -> CommunicationGraph:
        """A graph from its follower adjacency matrix.

        Parameters
        ----------
        adjacency : array_like, shape (n, n)
            Symmetric, zero diagonal, non-negative (2.1).
        vl_links : int, sequence of int, or ndarray, optional
            1-based numbers of the vehicles that hear the VL (default vehicle
            1), or a length-n numpy array of weights.

        Returns
        -------
        CommunicationGraph
        """
        A = np.asarray(adjacency, dtype=float)
        if A.ndim == 2 and A.shape[0] == A.shape[1] and A.shape[0] >= 1:
            vl_links = _vl_vector(vl_links, A.shape[0])
        return cls(A, vl_links)  # a bad matrix is reported by the validator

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
        A = np.zeros((n, n))
        for u, v, weight in graph.edges(data="weight", default=1.0):
            A[number[u], number[v]] = A[number[v], number[u]] = weight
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
           thesis). While the sample is disconnected, draw a new one, up to
           ``max_tries`` times.
        2. The ER graph is unweighted, so every spanning tree of it is
           "minimum". To make the choice random but reproducible, draw i.i.d.
           uniform weights for its edges from the same ``rng`` and take the
           minimum spanning tree of those
           (:func:`scipy.sparse.csgraph.minimum_spanning_tree`).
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
        rows, cols = np.triu_indices(n, k=1)
        for _ in range(max_tries):
            present = rng.random(rows.size) < p  # G(n, p)
            er = sp.coo_matrix(
                (np.ones(int(present.sum())), (rows[present], cols[present])), shape=(n, n)
            )
            ncomp, _labels = connected_components(er, directed=False)
            if ncomp == 1:
                break
        else:
            raise ValueError(
                f"no connected Erdős–Rényi graph G({n}, {p}) in {max_tries} tries: "
                "increase p or max_tries"
            )
        # uniform weights in (0, 1]: csgraph reads a zero weight as a missing edge
        weights = 1.0 - rng.random(er.nnz)
        weighted = sp.coo_matrix((weights, (er.row, er.col)), shape=(n, n))
        tree = minimum_spanning_tree(weighted).tocoo()
        A = np.zeros((n, n))
        A[tree.row, tree.col] = A[tree.col, tree.row] = 1.0
        return cls(A, _vl_vector(vl_links, n))

    # ------------------------------------------------------------------ matrices (2.1)-(2.4)

    @property
    def n(self) -> int:
        """Number of vehicles (followers)."""
        return self.adjacency.shape[0]

    @cached_property
    def degree(self) -> np.ndarray:
        """Degree matrix D, (2.3): diag of the row sums of A (n x n, read-only)."""
        return _readonly(np.diag(self.adjacency.sum(axis=1)))

    @cached_property
    def laplacian(self) -> np.ndarray:
        """Graph Laplacian L = D - A, (2.2) (n x n, read-only)."""
        return _readonly(self.degree - self.adjacency)

    @cached_property
    def extended_adjacency(self) -> np.ndarray:
        """Extended adjacency A_VL, (2.4): the VL is the last node, index n.

        ``A_VL[:n, :n] = A``, ``A_VL[:n, n] = A_VL[n, :n] = b``, ``A_VL[n, n] = 0``.
        """
        n = self.n
        A_vl = np.zeros((n + 1, n + 1))
        A_vl[:n, :n] = self.adjacency
        A_vl[:n, n] = A_vl[n, :n] = self.vl_links
        return _readonly(A_vl)

    @cached_property
    def eta(self) -> np.ndarray:
        """eta_i, the i-th row sum of A_VL for the followers, (4.4): A 1 + b (read-only).

        Every entry is positive, because every vehicle is reachable from the VL.
        """
        return _readonly(self.adjacency.sum(axis=1) + self.vl_links)

    # ------------------------------------------------------------------ structure

    @property
    def edges(self) -> list[tuple[int, int]]:
        """The undirected edges as 1-based pairs (i, j), i < j, in row order."""
        rows, cols = np.nonzero(np.triu(self.adjacency, k=1))
        return [(int(i) + 1, int(j) + 1) for i, j in zip(rows, cols, strict=True)]

    @property
    def leaders(self) -> list[int]:
        """1-based numbers of the vehicles that hear the virtual leader."""
        return [int(k) + 1 for k in np.flatnonzero(self.vl_links)]

    def neighbors(self, i: int) -> list[int]:
        """1-based numbers of the follower neighbours of vehicle ``i`` (1-based).

        The virtual leader is not listed; see :attr:`vl_links`.
        """
        i = _as_vehicle_number(i, self.n, "neighbors()")
        return [int(j) + 1 for j in np.flatnonzero(self.adjacency[i - 1])]

    def hops_from_leader(self) -> np.ndarray:
        """Hop distance of each vehicle from the virtual leader (int array, length n).

        A vehicle that hears the VL has 1; its neighbours that do not, 2; and
        so on. Vehicle i has ``hops[i-1] - 1`` vehicles between it and the VL.
        """
        return self._hops.copy()

    @cached_property
    def _hops(self) -> np.ndarray:
        hops = _bfs_hops(self.adjacency, np.flatnonzero(self.vl_links))
        return _readonly(hops + 1)

    @cached_property
    def diameter(self) -> int | float:
        """Diameter of the follower graph in hops (VL excluded).

        The longest shortest path between two vehicles; 0 for one vehicle, and
        ``math.inf`` if the follower graph is disconnected (allowed when each
        part hears the VL).
        """
        longest = 0
        for start in range(self.n):
            hops = _bfs_hops(self.adjacency, [start])
            if (hops < 0).any():
                return math.inf
            longest = max(longest, int(hops.max()))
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
            graph.add_edge(i, j, weight=float(self.adjacency[i - 1, j - 1]))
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
        A, b = self.adjacency, self.vl_links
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
        return np.array_equal(self.adjacency, other.adjacency) and np.array_equal(
            self.vl_links, other.vl_links
        )

    def __hash__(self) -> int:
        return hash((self.n, self.adjacency.tobytes(), self.vl_links.tobytes()))


def _bfs_hops(adjacency: np.ndarray, sources) -> np.ndarray:
    """Hops from the nearest source (0 at a source, -1 if unreachable)."""
    n = adjacency.shape[0]
    hops = np.full(n, -1, dtype=int)
    queue = deque()
    for s in sources:
        hops[s] = 0
        queue.append(int(s))
    while queue:
        i = queue.popleft()
        for j in np.flatnonzero(adjacency[i]):
            if hops[j] < 0:
                hops[j] = hops[i] + 1
                queue.append(int(j))
    return hops


def _validated(adjacency, vl_links) -> tuple[np.ndarray, np.ndarray]:
    """Check a follower adjacency and VL weights; return read-only float copies.

    The one place where a graph is validated; every constructor ends here.
    """
    try:
        A = np.array(adjacency, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(
            f"adjacency must be an n x n matrix of numbers, got {adjacency!r}"
        ) from None
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"adjacency must be a square n x n matrix, got shape {A.shape}")
    n = A.shape[0]
    if n < 1:
        raise ValueError("adjacency is empty: a graph needs at least one vehicle (n >= 1)")
    bad = np.argwhere(~np.isfinite(A))
    if bad.size:
        i, j = bad[0] + 1
        raise ValueError(
            f"adjacency[{i}, {j}] (vehicles {i}, {j}) is {A[i - 1, j - 1]}: "
            "weights must be finite numbers"
        )
    loops = np.flatnonzero(np.diag(A))
    if loops.size:
        k = int(loops[0]) + 1
        raise ValueError(
            f"self-loop at vehicle {k} (adjacency[{k}, {k}] = {A[k - 1, k - 1]:g}): "
            "the diagonal must be zero (Section 2.1)"
        )
    asym = np.argwhere(np.abs(A - A.T) > _SYMMETRY_TOL * np.maximum(1.0, np.abs(A)))
    if asym.size:
        i, j = asym[0] + 1
        raise ValueError(
            f"adjacency is not symmetric: a[{i}, {j}] = {A[i - 1, j - 1]:g} but "
            f"a[{j}, {i}] = {A[j - 1, i - 1]:g}; the consensus laws need an undirected "
            "graph (ERRATA C8)"
        )
    A = 0.5 * (A + A.T)
    neg = np.argwhere(A < 0)
    if neg.size:
        i, j = neg[0] + 1
        raise ValueError(
            f"negative weight {A[i - 1, j - 1]:g} on edge ({i}, {j}): weights must be >= 0"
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
    hops = _bfs_hops(A, np.flatnonzero(b))
    unreachable = np.flatnonzero(hops < 0) + 1
    if unreachable.size:
        verb = "is" if unreachable.size == 1 else "are"
        raise ValueError(
            f"{_vehicle_list(unreachable)} {verb} not reachable from the virtual leader: "
            "add an edge or a VL link"
        )
    return _readonly(A), _readonly(b)


THESIS_TREE = CommunicationGraph.from_edges(
    6, [(1, 2), (1, 3), (3, 4), (4, 5), (2, 6)], vl_links=(1,)
)
"""The thesis tree of Figure 5.4 as fixed by ERRATA C8.

Undirected edges 1-2, 1-3, 3-4, 4-5, 2-6; the VL is linked to vehicle 1 only,
so vehicle 5 has three vehicles between it and the VL (Section 5.3).
"""
