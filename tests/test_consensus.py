"""Reference consensus (4.4)-(4.5) and maximum-distance consensus (4.6)-(4.8)."""

import networkx as nx
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from formation_blocks.blocks.consensus import (
    NetworkedLinks,
    ideal_links,
    ideal_max_distance,
    max_distance_consensus,
    reference_consensus,
    true_max_distance,
)
from formation_blocks.blocks.graph import THESIS_TREE, CommunicationGraph
from formation_blocks.core.rotations import rotation_matrix
from formation_blocks.engine.model import simulate
from formation_blocks.formation import formation_diagram
from formation_blocks.metrics import consensus_performance, signal

KAPPA = 100.0
SEEDS = range(40)


def _random_graphs(count=40, sizes=(3, 6, 12)):
    for seed in range(count):
        n = sizes[seed % len(sizes)]
        yield CommunicationGraph.erdos_renyi_tree(n, rng=seed)


def test_consensus_block_labels_and_rd():
    block = reference_consensus([0.0, 2.0, 0.0], name="consensus3")
    assert block.state_labels == [f"xi[{k}]" for k in range(6)]
    assert block.input_labels[:2] == ["xi_nbr[0]", "xi_nbr[1]"]
    assert block.output_labels[12:18] == ["rd[0]", "rd[1]", "rd[2]", "p[0]", "p[1]", "p[2]"]
    xi = np.array([1.0, 2.0, 3.0, np.pi / 2, 0.0, 0.0])  # frame turned 90 deg about x
    out = block.output(0.0, xi, np.zeros(12))
    # (4.5): rd = r_c + W_R_R r_rel; turning (0, 2, 0) by 90 deg about x gives (0, 0, 2)
    np.testing.assert_allclose(out[12:15], [1.0, 2.0, 5.0], atol=1e-12)
    np.testing.assert_allclose(out[15:18], rotation_matrix(xi[3:]) @ [0, 2, 0], atol=1e-12)


@pytest.mark.parametrize("graph", [THESIS_TREE, *list(_random_graphs(12))])
def test_ideal_links_solve_the_algebraic_loop_of_4_4(graph):
    """Plug the block's answer back into (4.4) for every vehicle, and solve M dxi = rhs."""
    rng = np.random.default_rng(graph.n)
    n, A, b, eta = graph.n, graph.adjacency, graph.vl_links, graph.eta
    xi, xi_c, dxi_c = rng.normal(size=(n, 6)), rng.normal(size=6), rng.normal(size=6)
    out = ideal_links(graph, KAPPA).output(0.0, [], np.concatenate([xi.ravel(), xi_c, dxi_c]))
    xi_nbr, dxi_nbr = out[: 6 * n].reshape(n, 6), out[6 * n :].reshape(n, 6)
    dxi = dxi_nbr - KAPPA * (xi - xi_nbr)  # the consensus block's rate
    # (4.4) row by row
    for i in range(n):
        neighbours = sum(A[i, j] * (dxi[j] - KAPPA * (xi[i] - xi[j])) for j in range(n))
        leader = b[i] * (dxi_c - KAPPA * (xi[i] - xi_c))
        np.testing.assert_allclose(dxi[i], (neighbours + leader) / eta[i], atol=1e-9)
    # an independent sparse solve of the stacked loop M dxi = -kappa M xi + b (dxi_c + kappa xi_c)
    M = sp.csc_matrix(np.diag(eta) - A)
    rhs = -KAPPA * (M @ xi) + np.outer(b, dxi_c + KAPPA * xi_c)
    np.testing.assert_allclose(spla.spsolve(M, rhs), dxi, atol=1e-8)


def _sampled_consensus_map(graph, period, kappa=KAPPA):
    """Exact one-period map of the networked consensus of one component.

    State (xi, xi_rx, dxi_rx): between samples each vehicle integrates
    dxi = W dxi_rx - kappa (xi - W xi_rx) against the held messages; at the
    sample it sends (xi, dxi) which arrive one period later.
    """
    n = graph.n
    W = graph.adjacency / graph.eta[:, None]
    a = np.exp(-kappa * period)
    I, Z = np.eye(n), np.zeros((n, n))
    return np.block(
        [
            [a * I, (1 - a) * W, (1 - a) / kappa * W],
            [I, Z, Z],
            [-kappa * I, kappa * W, W],
        ]
    )


# the thesis's 10 ms in the fast loop; the two other periods are the same property
@pytest.mark.parametrize(
    "period",
    [
        pytest.param(0.001, marks=pytest.mark.slow),
        0.01,
        pytest.param(0.05, marks=pytest.mark.slow),
    ],
)
def test_networked_consensus_is_stable_on_thesis_tree_and_random_trees(period):
    radii = []
    for graph in [THESIS_TREE, *_random_graphs(60, sizes=(2, 4, 6, 10, 20, 40))]:
        radii.append(max(abs(np.linalg.eigvals(_sampled_consensus_map(graph, period)))))
    assert max(radii) < 1.0, f"largest spectral radius {max(radii):.6f}"


def test_one_sample_hold_of_dxi_alone_is_unstable_errata_c4():
    """The naive scheme of ERRATA C4: fresh xi_j, dxi_j held one 1 ms sample, Euler."""
    W = THESIS_TREE.adjacency / THESIS_TREE.eta[:, None]
    n, T = THESIS_TREE.n, 0.001
    # x[k+1] = x + T dxi[k]; dxi[k] = W dxi[k-1] - kappa (x[k] - W x[k])
    K = -KAPPA * (np.eye(n) - W)
    step = np.block([[np.eye(n) + T * K, T * W], [K, W]])
    assert max(abs(np.linalg.eigvals(step))) == pytest.approx(1.0357, abs=5e-4)


def test_networked_run_stays_bounded_and_far_vehicles_lag_most():
    """Section 5.3, Figures 5.6-5.7: J_alpha grows with the hop distance from the VL."""
    for graph in [THESIS_TREE, CommunicationGraph.erdos_renyi_tree(8, rng=11)]:
        diagram = formation_diagram(graph=graph, links="networked", correction=False)
        resp = simulate(
            diagram, np.linspace(0, 12, 1201), initial_state=diagram.info["initial_state"]
        )
        J = np.asarray(consensus_performance(resp))
        hops = graph.hops_from_leader()
        assert np.all(np.isfinite(resp.states))
        assert int(np.argmax(J)) == int(np.argmax(hops))
        # J_alpha is monotone in the hop distance (mean over vehicles at equal distance)
        means = [J[hops == h].mean() for h in sorted(set(hops))]
        assert np.all(np.diff(means) > 0)
        # and consensus is reached: every alpha_i ends within 1e-3 rad of alpha^r
        final = [signal(resp, f"xi{i}[3]")[-1] for i in range(1, graph.n + 1)]
        np.testing.assert_allclose(final, np.pi / 2, atol=1e-3)


def test_ideal_max_distance_is_4_6():
    p = np.random.default_rng(3).normal(size=(5, 3))
    out = ideal_max_distance(5).output(0.0, [], p.ravel())
    np.testing.assert_allclose(out, true_max_distance(p))
    np.testing.assert_allclose(out, np.r_[p.max(axis=0), p.min(axis=0)])


def _max_rounds(graph, p, rounds):
    """Run the sampled broadcast (4.8) for a fixed formation; zeta of every vehicle per round."""
    hops = max(1, int(graph.diameter))
    links = NetworkedLinks()
    blocks = [
        max_distance_consensus(len(graph.neighbors(i)), hops, links) for i in range(1, graph.n + 1)
    ]
    state = [np.tile(np.r_[p[i], p[i]], hops) for i in range(graph.n)]  # ERRATA C5
    history = []
    for _ in range(rounds + 1):
        msgs = [blk.output(0, state[i], np.r_[p[i], np.zeros(blk.ninputs - 3)])[6:]
                for i, blk in enumerate(blocks)]  # fmt: skip
        inputs = [
            np.concatenate([p[i - 1], *[msgs[j - 1] for j in graph.neighbors(i)]])
            for i in range(1, graph.n + 1)
        ]
        history.append(np.array([blk.output(0, state[i], inputs[i])[:6]
                                 for i, blk in enumerate(blocks)]))  # fmt: skip
        state = [blk.dynamics(0, state[i], inputs[i]) for i, blk in enumerate(blocks)]
    return history


@pytest.mark.parametrize("seed", SEEDS)
def test_max_distance_reaches_zeta_r_within_diameter_rounds(seed):
    graph = CommunicationGraph.erdos_renyi_tree(3 + seed % 10, rng=seed)
    p = np.random.default_rng(seed).normal(size=(graph.n, 3))
    diameter = int(graph.diameter)
    history = _max_rounds(graph, p, diameter + 2)
    zeta_r = true_max_distance(p)
    for k in range(diameter, diameter + 3):
        np.testing.assert_allclose(history[k], np.tile(zeta_r, (graph.n, 1)))
    # one hop per round: after k rounds vehicle i knows exactly the vehicles within k hops
    hops = dict(nx.all_pairs_shortest_path_length(graph.to_networkx()))
    nodes = sorted(hops)
    for k in range(diameter + 1):
        for i, node in enumerate(nodes):
            near = [j for j, other in enumerate(nodes) if hops[node][other] <= k]
            np.testing.assert_allclose(history[k][i], true_max_distance(p[near]))


def test_bad_consensus_inputs():
    with pytest.raises(ValueError, match="kappa"):
        reference_consensus([0, 0, 0], kappa=-1)
    with pytest.raises(ValueError, match="r_rel"):
        reference_consensus([0, np.nan, 0])
    with pytest.raises(ValueError, match="sample_period"):
        NetworkedLinks(sample_period=0)


def test_stamped_consensus_blocks_are_what_casadi_nlsys_builds():
    """Each vehicle's block is stamped from one; it behaves as a fresh one."""
    from formation_blocks.blocks.consensus import _consensus_functions, vector_signal
    from formation_blocks.core.adapt import symbolic_block
    from formation_blocks.core.block import casadi_nlsys, restamp

    r = np.array([1.0, -2.0, 0.5])
    a = reference_consensus(r, 40.0, name="consensus7", r_rel_name="r_rel_7")
    b = reference_consensus(2 * r, 40.0, name="consensus8", r_rel_name="r_rel_8")
    update, output = _consensus_functions()
    xi = vector_signal("xi", 6)
    fresh = casadi_nlsys(
        update, output, params={"kappa": 40.0, "r_rel_7": r},
        inputs=vector_signal("xi_nbr", 6) + vector_signal("dxi_nbr", 6),
        outputs=xi + vector_signal("dxi", 6) + vector_signal("rd", 3) + vector_signal("p", 3),
        states=xi, name="consensus7",
    )  # fmt: skip
    assert (a.name, a.params.keys(), a.state_labels) == (fresh.name, fresh.params.keys(),
                                                         fresh.state_labels)  # fmt: skip
    sa, sf = symbolic_block(a), symbolic_block(fresh)
    assert sa.param_spec == sf.param_spec and sa.update_p is sf.update_p
    np.testing.assert_array_equal(sa.param_default, sf.param_default)
    rng = np.random.default_rng(3)
    x, u = rng.normal(size=6), rng.normal(size=12)
    for call in ({}, {"r_rel_7": np.array([0.0, 0.0, 1.0]), "kappa": 7.0}):
        a._update_params(call)
        fresh._update_params(call)
        np.testing.assert_array_equal(a._rhs(0.0, x, u), fresh._rhs(0.0, x, u))
        np.testing.assert_array_equal(a._out(0.0, x, u), fresh._out(0.0, x, u))
    # siblings do not share their parameters
    assert np.array_equal(b.params["r_rel_8"], 2 * r) and "r_rel_7" not in b.params
    assert not np.array_equal(b._out(0.0, x, u), a._out(0.0, x, u))
    with pytest.raises(ValueError, match="sizes"):
        restamp(a, "bad", {"kappa": 1.0, "r_rel_9": np.zeros(2)})
