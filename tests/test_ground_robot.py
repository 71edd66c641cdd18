"""The ground robot: its linearization by hand, its limits, and mixed fleets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.blocks.ground_robot import ground_robot_limit_violation
from formation_blocks.blocks.trajectory import PiecewiseConstantTrajectory

THETA0, V0 = 0.7, 1.2  # a straight-line operating point: heading [rad], speed [m/s]


def test_plant_linearization_matches_the_hand_derivation():
    # x' = v cos th - l w sin th, y' = v sin th + l w cos th, z' = 0, th' = w, at w = 0
    p = fb.GroundRobotParams()
    lin = fb.linearize(fb.ground_robot(p), [0.3, -0.2, 0.0, THETA0], [V0, 0.0])
    c, s, l = math.cos(THETA0), math.sin(THETA0), p.l_ahead
    A = np.zeros((4, 4))
    A[0, 3], A[1, 3] = -V0 * s, V0 * c
    B = np.array([[c, -l * s], [s, l * c], [0, 0], [0, 1]])
    np.testing.assert_allclose(lin.A, A, atol=1e-12)
    np.testing.assert_allclose(lin.B, B, atol=1e-12)


def test_closed_loop_linearization_matches_the_hand_derivation():
    # On a straight line at speed V0 (no feed-forward: P_des - P = V0/k along the heading)
    # the law gives P' = k (P_des - P) and th' = k (-s e_x + c e_y) / l, so by hand:
    p = fb.GroundRobotParams()
    k, l = p.k_track, p.l_ahead
    c, s = math.cos(THETA0), math.sin(THETA0)
    x0 = np.array([1.0, 2.0, 0.0, THETA0])
    target = x0[:2] + V0 / k * np.array([c, s])
    lin = fb.linearize(fb.ground_robot_vehicle(p), x0, [*target, 0.0, 0.0])
    A = np.diag([-k, -k, 0.0, -V0 / l])  # the heading's pole: -v / l, it aligns with travel
    A[3, 0], A[3, 1] = k * s / l, -k * c / l
    B = np.zeros((4, 4))
    B[0, 0] = B[1, 1] = k
    B[3, 0], B[3, 1] = -k * s / l, k * c / l  # z_des and psi_des do not act
    np.testing.assert_allclose(lin.A, A, atol=1e-10)
    np.testing.assert_allclose(lin.B, B, atol=1e-10)
    speeds = (
        lin.C[4:6] @ np.zeros(4)
        + np.asarray(fb.ground_robot_vehicle(p).output(0, x0, [*target, 0, 0]))[4:6]
    )
    np.testing.assert_allclose(speeds, [V0, 0.0], atol=1e-12)  # the operating point is V0


def test_limits_are_held_and_the_target_reached():
    p = fb.GroundRobotParams(v_max=0.8, omega_max=1.0)
    veh = fb.ground_robot_vehicle(p)
    T = np.linspace(0, 20, 2001)
    goal = np.array([-4.0, 3.0])  # behind the robot: it must turn round
    u = np.vstack([np.full_like(T, goal[0]), np.full_like(T, goal[1]), 0 * T, 0 * T])
    resp = fb.simulate(veh, T, inputs=u, initial_state=[0, 0, 0, 0])
    v, omega = resp.outputs[4], resp.outputs[5]
    assert np.abs(v).max() <= p.v_max + 1e-12
    assert np.abs(omega).max() <= p.omega_max + 1e-12
    assert np.isclose(np.abs(v).max(), p.v_max) and np.isclose(np.abs(omega).max(), p.omega_max)
    np.testing.assert_allclose(resp.outputs[0:2, -1], goal, atol=1e-2)
    assert np.all(resp.outputs[2] == 0.0)  # the robot stays on its plane


def test_limits_model_by_hand():
    p = fb.GroundRobotParams(v_max=1.5, omega_max=2.0)
    # 2 m/s along x: 0.5 m/s over; a circle of radius 0.25 m at 1 m/s turns at 4 rad/s
    v = np.array([[2.0, 0.0, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.0]])
    a = np.array([[0.0, -4.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    out = ground_robot_limit_violation(p, v, a)
    np.testing.assert_allclose(out["speed"], [0.5, 0.0, 0.0])
    np.testing.assert_allclose(out["turn_rate"], [0.0, 2.0, 0.0])
    out = ground_robot_limit_violation(p, [[0.0], [0.0], [0.3]], [[0.0], [0.0], [0.0]])
    np.testing.assert_allclose(out["speed"], [0.3])  # it cannot climb at all


# a planar manoeuvre that ends at rest: 2 m along x and a turn by pi/8 about z
PLANAR = PiecewiseConstantTrajectory(
    [("x", 0, 2, 0.5), ("x", 2, 4, -0.5), ("gamma", 4, 5, math.pi / 8),
     ("gamma", 5, 6, -math.pi / 8)], duration=12.0,
)  # fmt: skip


@pytest.fixture(scope="module")
def mixed():
    return fb.run_formation(
        trajectory=PLANAR, vehicle_types={2: "ground_robot", 5: "ground_robot"}
    )


def test_mixed_fleet_converges_to_the_shape(mixed):
    m = mixed.metrics
    assert mixed.diagram.info["vehicle_types"][1] == "ground_robot"
    assert m["shape_error_max"] > 0.05  # the robots lag during the manoeuvre ...
    assert m["shape_error_final"] < min(5e-3, m["shape_error_max"] / 20)  # ... then hold it
    r2 = fb.signal(mixed.response, "r2", 3)
    rd2 = fb.signal(mixed.response, "rd2", 3)
    np.testing.assert_allclose(r2[:, -1], rd2[:, -1], atol=1e-2)
    assert np.all(r2[2] == 0.0)
    assert m["max_speed_violation"] == 0.0 and m["max_turn_rate_violation"] == 0.0


def test_switching_one_vehicle_type_changes_the_answer(mixed):
    other = fb.run_formation(
        trajectory=PLANAR, vehicle_types={2: "ground_robot", 5: "ground_robot", 3: "ground_robot"}
    )
    assert other.diagram.info["vehicle_types"][2] == "ground_robot"
    assert "vehicle3_ground_robot_theta" in other.diagram.state_labels
    assert np.all(fb.signal(other.response, "r3", 3)[2] == 0.0)
    assert other.metrics["J_total"] != pytest.approx(mixed.metrics["J_total"], rel=1e-3)
    # one robot's own speed limit, at call time: its violation and its speeds follow
    slow = fb.run_formation(
        trajectory=PLANAR, vehicle_types={2: "ground_robot", 5: "ground_robot"},
        params={"vehicle5.v_max": 0.4}, extra_outputs=("vehicle5.v", "vehicle2.v"),
    )  # fmt: skip
    assert slow.metrics["max_speed_violation"] > 0.4  # the frame's 1 m/s at vehicle 5
    assert np.abs(fb.signal(slow.response, "vehicle5_v")).max() <= 0.4 + 1e-9
    assert np.abs(fb.signal(slow.response, "vehicle2_v")).max() > 0.8  # its own 1.5


def test_a_ground_robot_off_its_plane_or_in_wind_is_refused():
    shape = np.array(fb.line(6))
    shape[1, 2] = 0.5
    with pytest.raises(ValueError, match=r"vehicle 2 is a ground robot .* z = 0.5 m"):
        fb.formation_diagram(shape=shape, vehicle_types={2: "ground_robot"})
    with pytest.raises(ValueError, match="act on quadrotors only"):
        fb.formation_diagram(
            vehicle_types={2: "ground_robot"}, disturbances={"wind": fb.WindSettings()}
        )
    with pytest.raises(ValueError, match=r"vehicle_params\[2\]: \['m'\] are not fields of Gro"):
        fb.formation_diagram(vehicle_types={2: "ground_robot"}, vehicle_params={2: {"m": 0.5}})
    with pytest.raises(ValueError, match=r"vehicle_types\[2\] = 'rover': choose one of"):
        fb.formation_diagram(vehicle_types={2: "rover"})
    with pytest.raises(ValueError, match=r"vehicle_params\[2\]: GroundRobotParams.v_max"):
        fb.formation_diagram(vehicle_types={2: "ground_robot"}, vehicle_params={2: {"v_max": -1}})
    # a robot a vehicle_factory builds is held to the same plane
    with pytest.raises(ValueError, match="vehicle 2 is a ground robot"):
        fb.formation_diagram(
            shape=shape,
            vehicle_factory=lambda i, name: (
                fb.ground_robot_vehicle(name=name) if i == 2 else fb.closed_loop_vehicle(name=name)
            ),
        )


# --------------------------------------------------------------------------- scenario files


def test_shipped_mixed_fleet_scenario_and_the_change_path():
    from formation_blocks.scenario import Scenario, load_scenario

    scenario = load_scenario("mixed_fleet")
    kwargs = scenario.formation_kwargs()
    assert kwargs["vehicle_types"] == {2: "ground_robot", 5: "ground_robot"}
    assert kwargs["vehicle_params"] == {3: {"m": 0.5}, 5: {"v_max": 1.2}}
    tables = scenario.to_dict()
    assert tables["ground_robot"]["2"] == {} and tables["ground_robot"]["5"] == {"v_max": 1.2}
    # make vehicle 3 a robot instead of a heavy quadrotor: the model's structure follows
    tables["ground_robot"]["3"] = {"l_ahead": 0.3}
    del tables["vehicle"]["3"]
    tables["ground_robot"]["v_max"] = 1.4  # every robot's, under its own values
    three = Scenario.from_dict(tables)
    assert three.formation_kwargs()["vehicle_types"] == dict.fromkeys((2, 3, 5), "ground_robot")
    assert three.vehicle_params() == {2: {"v_max": 1.4}, 3: {"v_max": 1.4, "l_ahead": 0.3},
                                      5: {"v_max": 1.2}}  # fmt: skip
    assert three.run_plan().structure != scenario.run_plan().structure
    assert three.run_plan().params["vehicle3.l_ahead"] == 0.3
    run = three.with_run(duration=1.0).run()
    assert run.diagram.info["vehicle_types"][2] == "ground_robot"
    assert np.all(fb.signal(run.response, "r3", 3)[2] == 0.0)


def test_scenario_refuses_what_a_ground_robot_cannot_be():
    from formation_blocks.scenario import Scenario, ScenarioError, load_scenario

    base = load_scenario("mixed_fleet").to_dict()

    def load(change):
        tables = json.loads(json.dumps(base))
        change(tables)
        return Scenario.from_dict(tables)

    with pytest.raises(ScenarioError, match=r"vehicle\.2\.m.*vehicle 2 is a ground robot"):
        load(lambda t: t["vehicle"].update({"2": {"m": 0.5}}))
    with pytest.raises(ScenarioError, match=r"ground_robot\.2\.m.*unknown key"):
        load(lambda t: t["ground_robot"]["2"].update({"m": 0.5}))
    with pytest.raises(ScenarioError, match=r"ground_robot\.5\.v_max.*must be positive"):
        load(lambda t: t["ground_robot"]["5"].update({"v_max": -1.0}))
    with pytest.raises(ScenarioError, match=r"ground_robot\.7.*vehicles are 1\.\.6"):
        load(lambda t: t["ground_robot"].update({"7": {}}))

    def lifted(t):
        t["formation"] = {"shape": "explicit", "positions": np.asarray(fb.line(6)).tolist()}
        t["formation"]["positions"][1][2] = 0.5

    with pytest.raises(ScenarioError, match=r"ground_robot\.2.*z = 0\.5 m"):
        load(lifted)

    def no_robots(t):
        del t["ground_robot"]["2"], t["ground_robot"]["5"]
        t["ground_robot"]["v_max"] = 1.0  # a robot constant, and no robot to take it

    with pytest.raises(ScenarioError, match=r"ground_robot.*no vehicle is a ground robot"):
        load(no_robots)
