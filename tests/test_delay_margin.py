"""Delay margin of the networked reference consensus: lifted map, closed form, simulation."""

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.network.delay_margin import (
    consensus_network,
    delay_margin,
    lifted_map,
    modal_radius,
    radius_formula,
    spectral_radius,
)
from formation_blocks.network.model import NetworkModel

T = 0.01


def _trees(count, sizes=(3, 5, 8, 12)):
    return [
        fb.CommunicationGraph.erdos_renyi_tree(sizes[s % len(sizes)], rng=100 + s)
        for s in range(count)
    ]


def test_zero_extra_delay_is_the_one_period_map():
    """d = 0: the map of test_consensus (xi, xi_rx, dxi_rx), written independently there."""
    from tests.test_consensus import _sampled_consensus_map

    for graph in [fb.THESIS_TREE, *_trees(4)]:
        np.testing.assert_allclose(lifted_map(graph, T, 0), _sampled_consensus_map(graph, T))


# the thesis's kappa and period in the fast loop; the other two are the same property
@pytest.mark.parametrize(
    "kappa, period",
    [
        (100.0, 0.01),
        pytest.param(10.0, 0.01, marks=pytest.mark.slow),
        pytest.param(100.0, 0.001, marks=pytest.mark.slow),
    ],
)
def test_full_lifted_map_modal_blocks_and_closed_form_agree(kappa, period):
    for graph in [fb.THESIS_TREE, *_trees(6)]:
        for d in (0, 1, 3, 6):
            full = spectral_radius(graph, period, d, kappa)
            assert modal_radius(graph, period, d, kappa) == pytest.approx(full, abs=1e-9)
            assert radius_formula(graph, period, d, kappa) == pytest.approx(full, abs=1e-9)


def test_no_finite_delay_margin_but_the_time_constant_grows_with_the_latency():
    margin = delay_margin(fb.THESIS_TREE, max_delay=20, required_time_constant=0.5)
    assert margin.rounds is None and margin.seconds is None  # stable for every d <= 20
    assert max(margin.radius) < 1
    assert np.all(np.diff(margin.radius) > 0)
    # tau = (1 + d) T / -ln max|mu(W)|: 0.154 s per 10 ms of latency on the thesis tree
    mu = 0.93718656
    np.testing.assert_allclose(
        margin.time_constant, (1 + np.arange(21)) * T / -np.log(mu), rtol=1e-6
    )
    assert margin.rounds_for_time_constant == 2


@pytest.mark.parametrize("graph_id, delay", [("thesis", 0), ("thesis", 4), ("random", 2)])
def test_compiled_simulation_decays_at_the_lifted_rate(graph_id, delay):
    graph = (
        fb.THESIS_TREE
        if graph_id == "thesis"
        else fb.CommunicationGraph.erdos_renyi_tree(7, rng=3)
    )
    diagram = consensus_network(graph, NetworkModel(delay=delay))
    x0 = np.zeros(diagram.nstates)
    rows = [k for k, label in enumerate(diagram.state_labels) if label.startswith("consensus")]
    x0[rows] = np.random.default_rng(1).normal(size=len(rows))
    rounds = 300
    resp = fb.simulate(diagram, np.linspace(0, rounds * T, rounds + 1), initial_state=x0)
    size = np.max(np.abs(resp.outputs), axis=0)
    w, a, b = delay + 1, 100, rounds
    rate = (size[b - w : b + 1].max() / size[a - w : a + 1].max()) ** (1 / (b - a))
    assert rate == pytest.approx(modal_radius(graph, T, delay), abs=2e-3)
    assert size[-1] < 0.5 * size[0]


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="period"):
        delay_margin(fb.THESIS_TREE, period=0)
    with pytest.raises(ValueError, match="delay"):
        lifted_map(fb.THESIS_TREE, T, -1)


def test_largest_mode_of_a_swarm_from_the_sparse_matrix_agrees_with_the_dense_one(monkeypatch):
    from formation_blocks.network import delay_margin as dm

    monkeypatch.setattr(dm, "_DENSE_MODES", 100)  # the sparse path from 101 vehicles on
    graph = fb.CommunicationGraph.erdos_renyi_tree(dm._DENSE_MODES + 100, rng=3)
    dense = float(np.max(np.abs(dm._modes(graph))))  # eigvalsh of the n x n matrix
    assert dm._largest_mode(graph) == pytest.approx(dense, rel=1e-9)  # ARPACK on the CSR
    assert dm.radius_formula(graph, 0.01, 2) == pytest.approx(
        max(np.exp(-1.0), dense ** (1 / 3)), rel=1e-9
    )
