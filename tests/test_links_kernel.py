"""The ideal links (4.4, ERRATA C4) as a compiled CSR kernel.

The kernel is hand-written C built with the real compiler. It must give the
numbers of the SX expansion it replaces bit for bit, on any graph: random
trees, dense random graphs with weights, several vehicles hearing the leader.
"""

import casadi as ca
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.blocks.consensus import (
    LINKS_KERNEL_MIN,
    _interleaved,
    ideal_links,
    ideal_max_distance,
)
from formation_blocks.core.adapt import symbolic_block
from formation_blocks.core.compose import compose
from formation_blocks.core.diagram import sparse_wiring
from formation_blocks.engine.codegen import simd as _simd
from formation_blocks.engine.model import compile_model

pytestmark = pytest.mark.skipif(not _simd.available(), reason="needs a C compiler")


def _random_graph(n: int, rng: np.random.Generator) -> fb.CommunicationGraph:
    """A connected weighted graph: a random tree plus random extra edges, 1-3 leaders."""
    order = rng.permutation(n) + 1
    edges = {(int(min(a, b)), int(max(a, b))) for a, b in
             ((order[k], order[rng.integers(0, k)]) for k in range(1, n))}  # fmt: skip
    for _ in range(n):
        a, b = rng.integers(1, n + 1, size=2)
        if a != b:
            edges.add((int(min(a, b)), int(max(a, b))))
    weighted = [(a, b, float(rng.uniform(0.2, 3.0))) for a, b in sorted(edges)]
    leaders = tuple(int(v) for v in rng.choice(np.arange(1, n + 1), rng.integers(1, 4), False))
    return fb.CommunicationGraph.from_edges(n, weighted, vl_links=leaders)


@pytest.mark.parametrize("n, seed", [(32, 1), (77, 2), (250, 3)])
def test_kernel_agrees_bit_for_bit_with_the_sx_expansion(n, seed):
    rng = np.random.default_rng(seed)
    graphs = [_random_graph(n, rng), fb.CommunicationGraph.erdos_renyi_tree(n, rng=seed)]
    for graph in graphs:
        block = symbolic_block(ideal_links(graph, kappa=float(rng.uniform(1, 200))))
        kernel = block.kernel()
        assert kernel is not None and kernel.class_name() == "External"
        for _ in range(3):
            u = rng.normal(scale=5.0, size=6 * n + 12)
            kappa = float(rng.uniform(0.1, 300))
            want = np.asarray(block.output_p(0.0, ca.DM(0, 1), u, kappa)).ravel()
            got = np.asarray(kernel(0.0, ca.DM(0, 1), u, kappa)).ravel()
            np.testing.assert_array_equal(got, want)
        # as the consensus blocks read them: the same numbers, vehicle by vehicle
        interleaved = block.kernel(_interleaved(n))
        np.testing.assert_array_equal(
            np.asarray(interleaved(0.0, ca.DM(0, 1), u, kappa)).ravel(), want[_interleaved(n)]
        )
        assert block.kernel(rng.permutation(12 * n)) is None  # any other order: not offered
        # and the law itself: every follower gets the weighted average of what it hears
        xi = u[: 6 * n].reshape(n, 6)
        W = np.diag(1 / graph.eta) @ graph.adjacency
        expected = W @ xi + np.outer(graph.vl_links / graph.eta, u[6 * n : 6 * n + 6])
        np.testing.assert_allclose(got[: 6 * n].reshape(n, 6), expected, rtol=1e-12, atol=1e-12)


def test_small_swarms_keep_the_interpreted_links():
    graph = fb.CommunicationGraph.erdos_renyi_tree(LINKS_KERNEL_MIN - 1, rng=1)
    assert symbolic_block(ideal_links(graph)).kernel is None


def test_the_swarm_path_uses_the_kernel_and_gives_the_same_run():
    """Composed with simd, the links leave the instruction list; the run is unchanged."""
    n = 48
    graph = fb.CommunicationGraph.erdos_renyi_tree(n, rng=5)
    diagram = fb.formation_diagram(shape=fb.grid(n), graph=graph, correction=True)
    blocks = [symbolic_block(b) for b in diagram.blocks]
    wiring = sparse_wiring(diagram)
    fast = compose(blocks, *wiring, simd=_simd.batched)
    links = next(b for b in blocks if b.kernel is not None)
    plain_links = compose([b if b is not links else _without_kernel(b) for b in blocks],
                          *wiring, simd=_simd.batched)  # fmt: skip
    # the kernel replaces the expansion: a multiply and an add per nonzero, xi and dxi
    nnz = graph.sparse_adjacency.nnz
    assert plain_links.update_p.n_instructions() - fast.update_p.n_instructions() > 3 * 6 * nnz
    timepts = np.linspace(0.0, 3.0, 31)
    model = compile_model(diagram, simd=True)
    resp = model.simulate(timepts, initial_state=diagram.info["initial_state"])
    x, P = ca.DM(resp.states[:, 7]), ca.DM(model.param_vector())
    np.testing.assert_array_equal(
        np.asarray(fast.update_p(0.7, x, 0.0, P)), np.asarray(plain_links.update_p(0.7, x, 0.0, P))
    )


def _without_kernel(block):
    import dataclasses

    return dataclasses.replace(block, kernel=None)


@pytest.mark.parametrize("n", [LINKS_KERNEL_MIN, 301])
def test_max_distance_kernel_agrees_bit_for_bit_signed_zeros_and_nan_included(n):
    """zeta^r (4.6) from the C loop: the same fmax/fmin chain as ca.mmax/ca.mmin."""
    block = symbolic_block(ideal_max_distance(n))
    kernel = block.kernel()
    assert kernel is not None and kernel.class_name() == "External"
    rng = np.random.default_rng(n)
    empty = ca.DM(0, 1)
    cases = [rng.normal(scale=3.0, size=3 * n) for _ in range(3)]
    cases.append(rng.choice([0.0, -0.0], size=3 * n))  # fmax(-0, +0): order decides
    cases.append(np.r_[np.zeros(3), -np.zeros(3 * n - 3)])  # +0 first, then -0 ties
    cases.append(np.r_[-np.zeros(3), np.zeros(3 * n - 3)])  # and the other way
    with_nan = rng.normal(size=3 * n)
    with_nan[rng.integers(0, 3 * n, size=7)] = np.nan
    with_nan[:3] = np.nan  # the chain's first operand
    cases.append(with_nan)
    for u in cases:
        want = np.asarray(block.output_p(0.0, empty, u, empty)).ravel()
        got = np.asarray(kernel(0.0, empty, u, empty)).ravel()
        np.testing.assert_array_equal(got, want)
        np.testing.assert_array_equal(np.signbit(got), np.signbit(want))
        p = u.reshape(n, 3)
        np.testing.assert_array_equal(got, np.r_[np.nanmax(p, axis=0), np.nanmin(p, axis=0)])
    assert symbolic_block(ideal_max_distance(LINKS_KERNEL_MIN - 1)).kernel is None
