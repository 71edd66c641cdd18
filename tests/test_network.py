"""Modelled links (formation_blocks.network.model): delay, jitter, loss, per-link periods."""

import re

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.core.adapt import symbolic_block
from formation_blocks.formation import formation_diagram
from formation_blocks.network.model import (
    NEVER,
    GilbertElliott,
    LinkSettings,
    NetworkModel,
    network_link,
    packet_schedule,
)

T = 0.01


def _run_link(link, rounds, packets):
    """Step a link block by hand; rx, msg_now (first value), age, valid per round."""
    blk = symbolic_block(link)
    x = np.zeros(blk.nstates)
    rx, now, age, valid = [], [], [], []
    for k in range(rounds):
        t = k * T
        y = np.asarray(blk.output(t, x, packets[k])).ravel()
        rx.append(y[0])
        now.append(y[12] if blk.ninputs > 12 else np.nan)
        age.append(y[-2])
        valid.append(y[-1])
        x = np.asarray(blk.step(t, x, packets[k])).ravel()
    return np.array(rx), np.array(now), np.array(age), np.array(valid)


def _expected(schedule, rounds):
    """Independent reference: the freshest packet arrived by round k (the receiver never goes back)."""
    arrival = schedule["arrival"]
    view = np.full(rounds, -1)
    for k in range(rounds):
        arrived = [m for m in range(k + 1) if 0 <= arrival[m] <= k]
        view[k] = max(arrived) if arrived else -1
    return view


@pytest.mark.parametrize(
    "settings",
    [
        LinkSettings(delay=0, loss=0.3),
        LinkSettings(delay=2, loss=0.0),
        LinkSettings(delay=(0, 3), loss=0.2),
        LinkSettings(delay=(1, 2), loss=GilbertElliott(p_gb=0.1, p_bg=0.3)),
        LinkSettings(delay=0, loss=0.0, send_every=3),
    ],
    ids=["bernoulli", "constant-delay", "jitter", "gilbert-elliott", "every-3rd"],
)
def test_link_delivers_the_freshest_arrived_packet_and_holds_it(settings):
    rounds = 160
    net = NetworkModel(seed=7, timeout=5)
    link = network_link(net, settings, stream=3, msg_size=6, name="l")
    packets = [np.r_[np.full(12, k + 1.0), np.full(6, k + 1.0)] for k in range(rounds)]
    rx, now, age, valid = _run_link(link, rounds, packets)
    sched = packet_schedule(rounds, net.seed, 3, settings, sample_period=T)
    view = _expected(sched, rounds)
    # rx during round k is view(k-1): the initial zeros (xi_j(0) = 0, ERRATA C1) in round 0
    expect_rx = np.r_[0.0, np.where(view[:-1] >= 0, view[:-1] + 1.0, 0.0)]
    np.testing.assert_array_equal(rx, expect_rx)
    expect_age = np.r_[1, [k - v if v >= 0 else k + 1 for k, v in enumerate(view[:-1], 1)]]
    np.testing.assert_array_equal(age, expect_age)
    np.testing.assert_array_equal(valid, (expect_age <= 5).astype(float))
    # the sampled max-distance consumer reads view(k) in round k, or the neutral message when stale
    fresh = np.array([(k - v if v >= 0 else k + 1) <= 5 for k, v in enumerate(view)])
    np.testing.assert_array_equal(now[fresh], (view + 1.0)[fresh])
    np.testing.assert_array_equal(now[~fresh], -1e6)
    lost = np.flatnonzero(sched["lost"] | ~sched["sent"].astype(bool))
    if settings.delay == (0, 0):
        # a dropped packet holds the last value: the receiver's value does not change
        for k in lost[lost + 1 < rounds]:
            assert rx[k + 1] == rx[k]
            assert age[k + 1] == age[k] + 1
        assert lost.size > 0


def test_loss_rates_and_bursts_follow_their_models():
    rounds = 20000
    bern = packet_schedule(rounds, 1, 0, LinkSettings(loss=0.25))
    assert bern["lost"].mean() == pytest.approx(0.25, abs=0.01)
    ge = GilbertElliott(p_gb=0.05, p_bg=0.25)
    bursty = packet_schedule(rounds, 1, 0, LinkSettings(loss=ge))["lost"]
    assert bursty.mean() == pytest.approx(ge.mean_loss, abs=0.02)
    runs = np.diff(np.flatnonzero(np.diff(np.r_[0, bursty, 0])))[::2]  # lengths of loss bursts
    assert runs.mean() == pytest.approx(1 / ge.p_bg, rel=0.15)
    jitter = packet_schedule(rounds, 1, 0, LinkSettings(delay=(1, 4)))["delay"]
    assert set(np.unique(jitter)) == {1, 2, 3, 4}
    np.testing.assert_allclose(np.bincount(jitter)[1:] / rounds, 0.25, atol=0.015)


def test_zero_extra_delay_and_no_loss_reproduce_todays_networked_mode():
    """The modelled links (one per directed edge, mixer, msg through the links) with
    delay 0 and loss 0 give today's broadcast links to rounding, on the thesis tree and a random tree."""
    t = np.linspace(0, 3, 301)
    for graph in (None, fb.CommunicationGraph.erdos_renyi_tree(7, rng=4)):
        base = formation_diagram(graph=graph, links="networked")
        plain = fb.simulate(base, t, initial_state=base.info["initial_state"])
        modelled = formation_diagram(graph=graph, links="networked", network=NetworkModel())
        model = fb.simulate(modelled, t, initial_state=modelled.info["initial_state"])
        assert plain.output_labels == model.output_labels
        np.testing.assert_allclose(model.outputs, plain.outputs, rtol=0, atol=1e-11)


def test_runs_are_deterministic_for_a_seed_and_differ_between_seeds():
    t = np.linspace(0, 2, 201)

    def run(seed):
        net = NetworkModel(delay=(0, 2), loss=0.3, seed=seed)
        diagram = formation_diagram(links="networked", network=net)
        return fb.simulate(diagram, t, initial_state=diagram.info["initial_state"]).outputs

    first, again, other = run(5), run(5), run(6)
    np.testing.assert_array_equal(first, again)
    assert np.max(np.abs(first - other)) > 1e-6


def test_bad_network_settings_name_the_setting():
    with pytest.raises(ValueError, match="delay"):
        NetworkModel(delay=-1)
    with pytest.raises(ValueError, match="jitter bounds"):
        NetworkModel(delay=(0.5, 2))
    with pytest.raises(ValueError, match="loss"):
        NetworkModel(loss=1.5)
    with pytest.raises(ValueError, match="GilbertElliott.p_bg"):
        GilbertElliott(p_gb=0.1, p_bg=2)
    with pytest.raises(ValueError, match="send_every"):
        LinkSettings(send_every=0)
    assert NEVER > 1e8


def test_links_table_keys_build_the_model_and_name_bad_keys():
    from formation_blocks.blocks.consensus import NetworkedLinks
    from formation_blocks.scenario.model import Scenario, ScenarioError

    def links(**keys):
        return Scenario.from_dict({"links": {"mode": "networked", **keys}}).links.network

    plain = links(sample_period=0.01)  # no model key: today's links, every number unchanged
    assert isinstance(plain, NetworkedLinks) and plain.sample_period == 0.01
    model = links(
        delay={"uniform": [1, 4]}, loss={"gilbert_elliott": {"p_gb": 0.05, "p_bg": 0.3}}, seed=1
    )
    assert model.delay == (1, 4) and model.loss == GilbertElliott(0.05, 0.3) and model.seed == 1
    assert links(delay=2, loss=0.1).delay == (2, 2)
    assert links(send_every=3).settings(1, 2).send_every == 3
    for keys, message in [
        ({"delay": -1}, "links.delay: -1 must not be negative"),
        ({"delay": {"uniform": [4, 1]}}, "links.delay: (4, 1) must have lo <= hi"),
        ({"delay": {"normal": 1}}, "links.delay.normal: unknown key"),
        ({"delay": 1.5}, "links.delay: expected whole sample periods"),
        ({"loss": 2}, "links.loss: 2.0 must be a probability"),
        ({"loss": {"gilbert_elliott": {"p_gb": 0.1, "p_bg": 3}}},
         "links.loss.gilbert_elliott.p_bg: 3 must be a probability"),
        ({"loss": {"gilbert_elliott": {"p_gb": 0.1}}}, "links.loss.gilbert_elliott: missing"),
        ({"seed": "a"}, "links.seed: expected an integer"),
        ({"send_every": 0}, "links.send_every: 0 must be"),
        ({"timeout": 0}, "links.timeout: 0 must be"),
    ]:  # fmt: skip
        with pytest.raises(ScenarioError, match="^" + re.escape(message)):
            links(**keys)
    with pytest.raises(ScenarioError, match='^links.delay: only used with mode = "networked"'):
        Scenario.from_dict({"links": {"delay": 2}})
