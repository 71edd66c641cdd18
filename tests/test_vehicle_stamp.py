"""Vehicles are stamped from one wired closed loop, not wired n times.

A stamped vehicle must be what ``ct.interconnect`` builds (the same wiring,
signals, parameters and python-control behaviour), and independent of its
siblings: a parameter set on one reaches that vehicle only.
"""

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.blocks.control import _wire_vehicle
from formation_blocks.blocks.params import QuadrotorParams, VehicleGains


def test_a_stamped_vehicle_is_what_interconnect_wires():
    params, gains = QuadrotorParams(m=0.5), VehicleGains(k1x=1.5)
    stamped = fb.closed_loop_vehicle(params, gains, name="vehicle7")
    wired = _wire_vehicle(params, gains, "vehicle7")
    assert stamped.name == "vehicle7"
    for attr in ("state_labels", "input_labels", "output_labels", "params", "dt"):
        assert getattr(stamped, attr) == getattr(wired, attr), attr
    for attr in ("connect_map", "input_map", "output_map"):
        np.testing.assert_array_equal(getattr(stamped, attr), getattr(wired, attr))
    assert [s.name for s in stamped.syslist] == [s.name for s in wired.syslist]
    timepts = np.linspace(0, 2, 201)
    u = [0.4, -0.3, 0.8, 0.1]
    a = ct.input_output_response(stamped, timepts, u, np.zeros(12))
    b = ct.input_output_response(wired, timepts, u, np.zeros(12))
    np.testing.assert_array_equal(a.states, b.states)
    np.testing.assert_array_equal(fb.simulate(stamped, timepts, u).states,
                                  fb.simulate(wired, timepts, u).states)  # fmt: skip


@pytest.mark.slow  # over 10 s
def test_stamped_siblings_do_not_share_parameters():
    one, two = fb.closed_loop_vehicle(name="one"), fb.closed_loop_vehicle(name="two")
    assert one.syslist[0] is not two.syslist[0] and one.params is not two.params
    one.params["k1x"] = 3.0  # a stiffer x loop on vehicle "one" only
    timepts = np.linspace(0, 3, 301)
    u = [1.0, 0.0, 0.0, 0.0]
    x_one = ct.input_output_response(one, timepts, u, np.zeros(12)).outputs[0]
    x_two = ct.input_output_response(two, timepts, u, np.zeros(12)).outputs[0]
    x_ref = ct.input_output_response(fb.closed_loop_vehicle(), timepts, u, np.zeros(12)).outputs[0]
    np.testing.assert_array_equal(x_two, x_ref)
    assert np.max(np.abs(x_one - x_two)) > 1e-3
    tight = {"rtol": 1e-9, "atol": 1e-11, "max_step": 0.01}
    x_one = ct.input_output_response(one, timepts, u, np.zeros(12), solve_ivp_kwargs=tight)
    eng_one = fb.simulate(one, timepts, u, dt=0.001).outputs[0]  # the engine reads it too
    np.testing.assert_allclose(eng_one, x_one.outputs[0], atol=1e-5)


def test_a_fleet_stamper_checks_once_and_gives_independent_vehicles():
    """formation_diagram's vehicles come from vehicle_stamper: each what closed_loop_vehicle
    gives for its name, with its own systems and params (checked once per fleet)."""
    import copy

    import pytest

    from formation_blocks.blocks.control import vehicle_stamper
    from formation_blocks.core.block import _shallow_copy

    params = QuadrotorParams(m=0.5)
    stamp = vehicle_stamper(params)
    a, b = stamp("vehicle1"), stamp("vehicle2")
    ref = fb.closed_loop_vehicle(params, name="vehicle2")
    assert (a.name, b.name) == ("vehicle1", "vehicle2")
    for attr in ("state_labels", "input_labels", "output_labels", "params"):
        assert getattr(b, attr) == getattr(ref, attr), attr
    np.testing.assert_array_equal(b.connect_map, ref.connect_map)
    assert a.params is not b.params and a.syslist[1] is not b.syslist[1]
    assert a.syslist[1].params is not b.syslist[1].params
    with pytest.raises(ValueError, match="wind, wind|each at most once"):
        vehicle_stamper(params, disturbances=("wind", "wind"))
    # the copy the stamps are made with is copy.copy's
    for obj in (ref, ref.syslist[0]):
        mine, theirs = _shallow_copy(obj), copy.copy(obj)
        assert type(mine) is type(theirs) and mine.__dict__ == theirs.__dict__ and mine is not obj
    diagram = fb.formation_diagram(vehicle=params)
    vehicles = [blk for blk in diagram.blocks if blk.name.startswith("vehicle")]
    assert [v.name for v in vehicles] == [f"vehicle{i}" for i in range(1, 7)]
    assert len({id(v.params) for v in vehicles}) == 6
