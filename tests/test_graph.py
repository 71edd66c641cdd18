"""CommunicationGraph: the matrices of Section 2.1, the thesis tree, the random tree of 5.2.1."""

import math

import networkx as nx
import numpy as np
import pytest

from formation_blocks.blocks.graph import THESIS_TREE, CommunicationGraph

# (2.1): the five-vehicle example of Figure 2.1
A_EXAMPLE = np.array(
    [
        [0, 1, 1, 0, 0],
        [1, 0, 1, 1, 1],
        [1, 1, 0, 1, 0],
        [0, 1, 1, 0, 0],
        [0, 1, 0, 0, 0],
    ],
    dtype=float,
)
# (2.4): the same graph with the VL linked to vehicles 1 and 3 (Figure 2.2)
A_VL_EXAMPLE = np.array(
    [
        [0, 1, 1, 0, 0, 1],
        [1, 0, 1, 1, 1, 0],
        [1, 1, 0, 1, 0, 1],
        [0, 1, 1, 0, 0, 0],
        [0, 1, 0, 0, 0, 0],
        [1, 0, 1, 0, 0, 0],
    ],
    dtype=float,
)

EXAMPLES = [
    THESIS_TREE,
    CommunicationGraph.from_adjacency(A_EXAMPLE, vl_links=[1, 3]),
    CommunicationGraph.from_edges(4, [(1, 2, 0.5), (2, 3, 2.0), (3, 4), (1, 4)], vl_links=[2]),
    CommunicationGraph.erdos_renyi_tree(9, rng=1),
]


def test_extended_adjacency_matches_2_4():
    g = CommunicationGraph.from_adjacency(A_EXAMPLE, vl_links=[1, 3])
    np.testing.assert_array_equal(g.extended_adjacency, A_VL_EXAMPLE)
    np.testing.assert_array_equal(g.adjacency, A_EXAMPLE)
    np.testing.assert_array_equal(g.vl_links, [1, 0, 1, 0, 0])
    # (4.4): eta_i is the i-th row sum of A_VL
    np.testing.assert_array_equal(g.eta, A_VL_EXAMPLE.sum(axis=1)[:5])


def test_degree_and_laplacian_of_2_1():
    g = CommunicationGraph.from_adjacency(A_EXAMPLE, vl_links=[1, 3])
    np.testing.assert_array_equal(g.degree, np.diag([2, 4, 3, 2, 1]))  # (2.3)
    np.testing.assert_array_equal(g.laplacian, np.diag([2, 4, 3, 2, 1]) - A_EXAMPLE)  # (2.2)


@pytest.mark.parametrize("g", EXAMPLES, ids=repr)
def test_laplacian_rows_sum_to_zero_and_psd(g):
    L = g.laplacian
    np.testing.assert_allclose(L.sum(axis=1), 0, atol=1e-12)
    np.testing.assert_array_equal(L, L.T)
    eig = np.linalg.eigvalsh(L)
    assert eig.min() > -1e-10
    # a connected graph has exactly one zero eigenvalue
    if g.diameter != math.inf:
        assert np.sum(np.abs(eig) < 1e-9) == 1
    np.testing.assert_allclose(g.eta, g.extended_adjacency[: g.n].sum(axis=1))


@pytest.mark.parametrize("g", EXAMPLES, ids=repr)
def test_arrays_are_read_only(g):
    for array in (g.adjacency, g.vl_links, g.laplacian, g.degree, g.extended_adjacency, g.eta):
        with pytest.raises(ValueError, match="read-only"):
            array[0] = 5.0


def test_thesis_tree():
    g = THESIS_TREE
    assert g.n == 6
    assert sorted(g.edges) == [(1, 2), (1, 3), (2, 6), (3, 4), (4, 5)]
    assert g.leaders == [1]
    assert len(g.edges) == g.n - 1 and g.is_tree()
    # vehicle 5 has three vehicles (1, 3, 4) between it and the VL (Section 5.3)
    np.testing.assert_array_equal(g.hops_from_leader(), [1, 2, 2, 3, 4, 3])
    assert g.diameter == 5  # 5-4-3-1-2-6
    assert g.neighbors(1) == [2, 3]
    assert g.neighbors(5) == [4]
    np.testing.assert_array_equal(g.eta, [3, 2, 2, 2, 1, 1])


def test_thesis_tree_eigenvalue_near_minus_one():
    """ERRATA C4: D_eta^-1 A of the thesis tree has an eigenvalue -0.937."""
    g = THESIS_TREE
    eig = np.linalg.eigvals(np.diag(1 / g.eta) @ g.adjacency).real
    nearest = eig[np.argmin(np.abs(eig + 1))]
    assert round(nearest, 3) == -0.937


def test_from_edges_weights_and_repr():
    g = CommunicationGraph.from_edges(3, [(1, 2, 0.5), (3, 2)], vl_links=(2,))
    assert g.adjacency[0, 1] == g.adjacency[1, 0] == 0.5
    assert g.adjacency[1, 2] == 1.0
    assert repr(g) == "CommunicationGraph(n=3, edges=[(1, 2, 0.5), (2, 3, 1.0)], vl_links=(2,))"
    assert repr(THESIS_TREE).startswith("CommunicationGraph(n=6, edges=[(1, 2), (1, 3)")


def test_vl_weight_vector_and_single_vehicle():
    g = CommunicationGraph.from_adjacency(A_EXAMPLE, vl_links=np.array([0, 0, 2.0, 0, 0]))
    np.testing.assert_array_equal(g.vl_links, [0, 0, 2, 0, 0])
    assert g.extended_adjacency[2, 5] == g.extended_adjacency[5, 2] == 2.0
    one = CommunicationGraph.from_edges(1, [])
    assert one.n == 1 and one.diameter == 0 and one.edges == []
    np.testing.assert_array_equal(one.hops_from_leader(), [1])
    np.testing.assert_array_equal(one.extended_adjacency, [[0, 1], [1, 0]])


def test_disconnected_followers_allowed_when_each_part_hears_the_vl():
    g = CommunicationGraph.from_edges(4, [(1, 2), (3, 4)], vl_links=[1, 3])
    assert g.diameter == math.inf
    assert not g.is_tree()
    np.testing.assert_array_equal(g.hops_from_leader(), [1, 2, 1, 2])


def test_networkx_round_trip():
    G = nx.Graph()
    G.add_edges_from([(10, 20), (20, 30), (10, 40)])  # sorted: 10->1, 20->2, 30->3, 40->4
    g = CommunicationGraph.from_networkx(G, vl_links=[3])
    assert sorted(g.edges) == [(1, 2), (1, 4), (2, 3)]
    np.testing.assert_array_equal(g.hops_from_leader(), [3, 2, 1, 4])
    back = CommunicationGraph.from_networkx(g.to_networkx(), vl_links=[3])
    assert back == g and hash(back) == hash(g)
    with_vl = THESIS_TREE.to_networkx(include_leader=True)
    assert set(with_vl.neighbors("VL")) == {1}
    weighted = nx.Graph()
    weighted.add_edge("a", "b", weight=0.25)
    assert CommunicationGraph.from_networkx(weighted).adjacency[0, 1] == 0.25


@pytest.mark.parametrize("n", [2, 6, 20])
def test_erdos_renyi_tree_is_a_reproducible_spanning_tree(n):
    trees = []
    for seed in range(50):
        g = CommunicationGraph.erdos_renyi_tree(n, rng=seed)
        assert g.is_tree(), seed
        assert len(g.edges) == n - 1
        assert nx.is_tree(g.to_networkx())
        assert set(np.unique(g.adjacency)) <= {0.0, 1.0}
        assert (g.hops_from_leader() >= 1).all()
        assert g == CommunicationGraph.erdos_renyi_tree(n, rng=seed)  # same seed, same tree
        trees.append(g)
    distinct = {tuple(g.edges) for g in trees}
    if n == 2:
        assert distinct == {((1, 2),)}
    else:
        assert len(distinct) > 40  # different seeds, different trees


def test_erdos_renyi_tree_accepts_a_generator():
    a = CommunicationGraph.erdos_renyi_tree(8, rng=np.random.default_rng(7))
    b = CommunicationGraph.erdos_renyi_tree(8, rng=7)
    assert a == b
    rng = np.random.default_rng(7)
    first = CommunicationGraph.erdos_renyi_tree(8, rng=rng)
    second = CommunicationGraph.erdos_renyi_tree(8, rng=rng)  # the generator moves on
    assert first == a and second != first
    assert CommunicationGraph.erdos_renyi_tree(1, rng=0).n == 1


def test_erdos_renyi_tree_errors():
    with pytest.raises(ValueError, match=r"no connected Erdős–Rényi graph G\(6, 1e-09\)"):
        CommunicationGraph.erdos_renyi_tree(6, p=1e-9, rng=0, max_tries=5)
    with pytest.raises(ValueError, match=r"p = 0: the edge probability must lie in \(0, 1\]"):
        CommunicationGraph.erdos_renyi_tree(6, p=0)
    with pytest.raises(ValueError, match="n = 0: a graph needs at least one vehicle"):
        CommunicationGraph.erdos_renyi_tree(0)


def test_plot_draws_the_vl(tmp_path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ax = THESIS_TREE.plot()
    assert "VL linked to 1" in ax.get_title()
    labels = {t.get_text() for t in ax.texts}
    assert labels == {"VL", "1", "2", "3", "4", "5", "6"}
    plt.close(ax.figure)


# ---------------------------------------------------------------------- validation


@pytest.mark.parametrize(
    ("adjacency", "vl_links", "message"),
    [
        (np.zeros((2, 3)), [1, 0], r"square n x n matrix, got shape \(2, 3\)"),
        (np.zeros(3), [1, 0, 0], r"square n x n matrix, got shape \(3,\)"),
        (np.zeros((0, 0)), [], "at least one vehicle"),
        ([[0, 1], [0, 0]], [1, 0], r"not symmetric: a\[1, 2\] = 1 but a\[2, 1\] = 0"),
        ([[0, 1, 0], [1, 2, 0], [0, 0, 0]], [1, 0, 0], "self-loop at vehicle 2"),
        ([[0, -1], [-1, 0]], [1, 0], r"negative weight -1 on edge \(1, 2\)"),
        ([[0, np.nan], [np.nan, 0]], [1, 0], r"adjacency\[1, 2\] .* is nan"),
        ([[0, 1], [1, 0]], [1, 0, 0], "vl_links has 3 entries but the graph has 2 vehicles"),
        ([[0, 1], [1, 0]], [1, -1], "vl_links weight of vehicle 2 is -1"),
        ([[0, 1], [1, 0]], [0, np.nan], "vl_links weight of vehicle 2 is nan"),
        ([[0, 1], [1, 0]], [0, 0], "no vehicle is linked to the virtual leader"),
        (
            [[0, 1, 0], [1, 0, 0], [0, 0, 0]],
            [1, 0, 0],
            "vehicle 3 is not reachable from the virtual leader: add an edge or a VL link",
        ),
    ],
)
def test_direct_constructor_rejects(adjacency, vl_links, message):
    with pytest.raises(ValueError, match=message):
        CommunicationGraph(adjacency, vl_links)


def test_unreachable_vehicles_are_named():
    with pytest.raises(
        ValueError,
        match="^vehicles 5, 6 are not reachable from the virtual leader: "
        "add an edge or a VL link$",
    ):
        CommunicationGraph.from_edges(6, [(1, 2), (2, 3), (3, 4), (5, 6)], vl_links=(1,))


@pytest.mark.parametrize(
    ("edges", "vl_links", "message"),
    [
        ([(1, 7)], (1,), r"edge \(1, 7\) names vehicle 7 but vehicles are numbered 1..3"),
        ([(0, 1)], (1,), r"names vehicle 0 but vehicles are numbered 1..3"),
        ([(2, 2)], (1,), "self-loop at vehicle 2"),
        ([(1, 2), (2, 1), (2, 3)], (1,), r"edge \(2, 1\) is listed twice"),
        ([(1, 2, 0.0), (2, 3)], (1,), "has weight 0: omit the edge"),
        ([(1, 2, -1.0), (2, 3)], (1,), r"negative weight -1 on edge \(1, 2\)"),
        ([(1, 2, 3, 4)], (1,), r"give an edge as \(i, j\) or \(i, j, weight\)"),
        ([(1, 2), (2, 3)], (4,), "vl_links names vehicle 4 but vehicles are numbered 1..3"),
        ([(1, 2), (2, 3)], (1, 1), "vl_links lists vehicle 1 twice"),
        ([(1, 2), (2, 3)], (), "no vehicle is linked to the virtual leader"),
        ([(1, 2), (2, 3)], [1.0], "vehicle numbers must be integers 1..3"),
        ([(1, 2), (2, 3)], np.array([1.0]), "vl_links has 1 entry but the graph has 3"),
        ([(1.5, 2)], (1,), r"1.5 is not a vehicle number"),
    ],
)
def test_from_edges_rejects(edges, vl_links, message):
    with pytest.raises(ValueError, match=message):
        CommunicationGraph.from_edges(3, edges, vl_links=vl_links)


def test_other_constructor_errors():
    with pytest.raises(ValueError, match="n = 0: a graph needs at least one vehicle"):
        CommunicationGraph.from_edges(0, [])
    with pytest.raises(ValueError, match="networkx graph is directed"):
        CommunicationGraph.from_networkx(nx.DiGraph([(1, 2)]))
    with pytest.raises(ValueError, match="neighbors.. names vehicle 7"):
        THESIS_TREE.neighbors(7)
    with pytest.raises(ValueError, match="self-loop at vehicle 1"):
        G = nx.Graph([(1, 1), (1, 2)])
        CommunicationGraph.from_networkx(G)


# --------------------------------------------------------------------------- sparse, scipy


@pytest.mark.parametrize("seed", range(5))
def test_diameter_agrees_with_networkx(seed):
    import networkx as nx

    tree = CommunicationGraph.erdos_renyi_tree(60, p=0.1, rng=seed)
    assert tree.is_tree()
    assert tree.diameter == nx.diameter(tree.to_networkx())  # two sweeps on a tree
    rng = np.random.default_rng(seed)
    extra = {tuple(sorted(rng.choice(60, 2, replace=False) + 1)) for _ in range(15)}
    cyclic = CommunicationGraph.from_edges(60, sorted(set(tree.edges) | extra))
    assert not cyclic.is_tree()
    assert cyclic.diameter == nx.diameter(cyclic.to_networkx())  # blocked BFS from all


def test_gnp_edges_are_a_fair_sample():
    from formation_blocks.blocks.random_graph import _gnp_edges

    n, p = 400, 0.05
    rows, cols = _gnp_edges(n, p, np.random.default_rng(3))
    pairs = set(zip(rows.tolist(), cols.tolist(), strict=True))
    assert len(pairs) == rows.size  # no pair twice
    assert (rows >= 0).all() and (rows < cols).all() and (cols < n).all()
    total = n * (n - 1) // 2
    assert abs(rows.size - p * total) < 5 * np.sqrt(total * p * (1 - p))
    # every row is hit about as often as it has pairs (rows near the end have few)
    per_row = np.bincount(rows, minlength=n)
    np.testing.assert_allclose(per_row[:100].mean(), p * (n - 1 - np.arange(100)).mean(), rtol=0.1)
    full_rows, full_cols = _gnp_edges(7, 1.0, np.random.default_rng(0))
    assert list(zip(full_rows.tolist(), full_cols.tolist(), strict=True)) == [
        (i, j) for i in range(7) for j in range(i + 1, 7)
    ]


def test_a_swarm_graph_never_builds_a_dense_matrix():
    from formation_blocks.blocks.consensus import ideal_links

    g = CommunicationGraph.erdos_renyi_tree(2000, p=0.003, rng=0)
    assert g.is_tree() and g.diameter > 0 and g.hops_from_leader().max() > 1
    assert len(g.edges) == 1999 and g.neighbors(1) and g.eta.shape == (2000,)
    ideal_links(g)
    assert "adjacency" not in vars(g)  # the dense n x n view was never asked for
    assert g.sparse_adjacency.nnz == 2 * 1999


def test_the_same_seed_gives_the_same_tree():
    a = CommunicationGraph.erdos_renyi_tree(50, p=0.2, rng=11)
    b = CommunicationGraph.erdos_renyi_tree(50, p=0.2, rng=11)
    assert a == b and hash(a) == hash(b)
    assert a != CommunicationGraph.erdos_renyi_tree(50, p=0.2, rng=12)


@pytest.mark.parametrize("n, p, seed", [(6, 0.6, 1), (40, 0.05, 2), (300, 0.6, 3), (1200, 0.6, 4),
                                        (800, 0.02, 5), (500, 1.0, 6)])  # fmt: skip
def test_spanning_tree_from_the_light_edges_is_the_whole_graphs(n, p, seed):
    """The tree from the edges below the threshold is scipy's tree of all edges."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import minimum_spanning_tree

    from formation_blocks.blocks.random_graph import _gnp_edges, _minimum_spanning_tree

    rng = np.random.default_rng(seed)
    rows, cols = _gnp_edges(n, p, rng)
    weights = 1.0 - rng.random(rows.size)
    fast = _minimum_spanning_tree(rows, cols, weights, n, p)
    full = minimum_spanning_tree(sp.coo_matrix((weights, (rows, cols)), shape=(n, n)))
    assert fast.nnz == full.nnz == n - 1 or sp.csgraph.connected_components(full)[0] > 1
    assert (sp.csr_matrix(fast) != sp.csr_matrix(full)).nnz == 0
    # the same seed still gives the same tree through the public constructor
    a = CommunicationGraph.erdos_renyi_tree(n, p=max(p, 0.3), rng=seed)
    b = CommunicationGraph.erdos_renyi_tree(n, p=max(p, 0.3), rng=seed)
    assert (a.sparse_adjacency != b.sparse_adjacency).nnz == 0


def _full_procedure_tree(n, p, rng):
    """Section 5.2.1 step by step over the whole sample: G(n, p) until connected, then
    uniform weights and scipy's minimum spanning tree of all its edges."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

    from formation_blocks.blocks.random_graph import _gnp_edges

    while True:
        rows, cols = _gnp_edges(n, p, rng)
        er = sp.coo_matrix((np.ones(rows.size), (rows, cols)), shape=(n, n))
        if connected_components(er, directed=False)[0] == 1:
            break
    weights = 1.0 - rng.random(er.nnz)
    return minimum_spanning_tree(sp.coo_matrix((weights, (er.row, er.col)), shape=(n, n)))


@pytest.mark.parametrize("n, p, seed", [(2, 0.6, 0), (6, 0.6, 1), (30, 0.08, 7), (300, 0.6, 3),
                                        (1000, 0.6, 1), (800, 0.01, 5), (200, 1.0, 6)])  # fmt: skip
@pytest.mark.parametrize("shortcut", [True, False])
def test_erdos_renyi_tree_is_the_full_procedures_tree_and_leaves_the_rng_alike(
    n, p, seed, shortcut, monkeypatch
):
    """The shortcut (no connectivity search over all edges once the light edges
    span) gives the full procedure's tree and leaves the generator in its state. At
    p = 0.08, n = 30 and p = 0.01, n = 800 samples are often disconnected (redrawn).
    Without the shortcut (a threshold so low that the light edges never span) the
    generator is rewound and the full path taken."""
    import scipy.sparse as sp

    from formation_blocks.blocks import random_graph

    if not shortcut:
        monkeypatch.setattr(random_graph, "_light_threshold", lambda n, p: 0.5 / max(n, 2))

    ours, theirs = np.random.default_rng(seed), np.random.default_rng(seed)
    graph = CommunicationGraph.erdos_renyi_tree(n, p=p, rng=ours)
    tree = sp.csr_matrix(_full_procedure_tree(n, p, theirs))
    want = sp.csr_matrix((tree + tree.T) != 0, dtype=float)
    assert graph.is_tree() and graph.sparse_adjacency.nnz == 2 * (n - 1)
    assert (graph.sparse_adjacency != want).nnz == 0
    assert ours.random() == theirs.random()  # the same draws were taken


# many samples of a large graph
@pytest.mark.slow
def test_a_large_sample_draws_only_its_light_edges_with_the_same_distribution(monkeypatch):
    """Past SPARSE_EDGES only the edges up to the light weight are drawn, band after
    band while they do not connect; the trees' distribution is the full procedure's.
    n = 4 has 16 spanning trees; with a light weight of 0.2 most samples take the
    bands up to weight 1, and some are redrawn (p = 0.6: 11 % are disconnected)."""
    from formation_blocks.blocks import random_graph

    monkeypatch.setattr(random_graph, "_light_threshold", lambda n, p: 0.2)
    drawn = random_graph._gnp_pairs
    calls = []
    monkeypatch.setattr(
        random_graph, "_gnp_pairs", lambda n, q, rng: calls.append(q) or drawn(n, q, rng)
    )
    samples, n, p = 1500, 4, 0.6

    def count(trees):
        out = {}
        for tree in trees:
            key = tuple(sorted((int(min(i, j)), int(max(i, j)))
                               for i, j in zip(tree.row, tree.col, strict=True)))  # fmt: skip
            out[key] = out.get(key, 0) + 1
        return out

    rng, ref = np.random.default_rng(1), np.random.default_rng(2)
    ours = count(random_graph.sparse_tree(n, p, rng, 100) for _ in range(samples))
    assert min(calls) == pytest.approx(p * 0.2) and max(calls) < 1.0  # never all pairs
    monkeypatch.setattr(random_graph, "_gnp_pairs", drawn)
    theirs = count(_full_procedure_tree(n, p, ref).tocoo() for _ in range(samples))
    assert set(ours) == set(theirs) and len(ours) == 16  # Cayley: 4^(4-2) trees
    for key, seen in theirs.items():  # each tree about 1/16: binomial sd about 9 draws
        assert abs(ours[key] - seen) < 5 * np.sqrt(2 * seen), (key, ours[key], seen)
    monkeypatch.setattr(random_graph, "SPARSE_EDGES", 0)  # the public constructor takes it
    graph = CommunicationGraph.erdos_renyi_tree(n, p=p, rng=np.random.default_rng(1))
    first = random_graph.sparse_tree(n, p, np.random.default_rng(1), 1000)
    assert sorted(graph.edges) == sorted((int(i) + 1, int(j) + 1) for i, j in zip(
        np.minimum(first.row, first.col), np.maximum(first.row, first.col), strict=True))  # fmt: skip


def test_a_large_sample_is_reproducible_and_refuses_when_never_connected(monkeypatch):
    from formation_blocks.blocks import random_graph

    monkeypatch.setattr(random_graph, "SPARSE_EDGES", 0)
    a = CommunicationGraph.erdos_renyi_tree(500, p=0.6, rng=3)
    assert a.is_tree() and len(a.edges) == 499
    assert a == CommunicationGraph.erdos_renyi_tree(500, p=0.6, rng=3)
    assert a != CommunicationGraph.erdos_renyi_tree(500, p=0.6, rng=4)
    monkeypatch.setattr(random_graph, "_light_threshold", lambda n, p: 0.5)  # drawn in bands
    with pytest.raises(ValueError, match=r"no connected Erdős–Rényi graph G\(60, 0.001\) in 3"):
        CommunicationGraph.erdos_renyi_tree(60, p=0.001, rng=0, max_tries=3)
