"""The wind block: drag on the air-relative velocity, gust statistics, zero wind changes nothing."""

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.metrics import signal
from formation_blocks.scenario.model import Scenario, ScenarioError

P, GAINS = fb.QuadrotorParams(), fb.VehicleGains()


def _tilt_and_offset(wind_x: float) -> tuple[float, float]:
    """Drag balance of a vehicle at rest in a wind w along x: tan(theta) = -k w|w| / (m g),
    (3.11) and (3.29); the position PD (3.51) holds that tilt with e_x = theta / k1x."""
    theta = np.arctan(-P.k_aer_x * wind_x * abs(wind_x) / (P.m * P.g))
    return theta, -theta / GAINS.k1x


def test_constant_wind_tilts_the_hovering_vehicle_by_the_drag_balance():
    veh = fb.closed_loop_vehicle(disturbances=("wind",))
    assert veh.input_labels == [
        "x_des",
        "y_des",
        "z_des",
        "psi_des",
        *fb.VEHICLE_DISTURBANCES["wind"],
    ]
    T = np.linspace(0, 60, 601)
    for w in (1.0, -1.4):
        resp = fb.simulate(veh, T, inputs=[0, 0, 0, 0, w, 0, 0], initial_state=np.zeros(12))
        theta, offset = _tilt_and_offset(w)
        assert resp.outputs[4, -1] == pytest.approx(theta, rel=1e-6)  # pitch
        assert resp.outputs[0, -1] == pytest.approx(offset, rel=1e-5)  # blown downwind
        assert abs(resp.outputs[2, -1]) < 1e-9  # (3.35) still carries the weight
        assert np.max(np.abs(resp.outputs[[1, 3], :])) < 1e-12  # nothing sideways


def test_a_vertical_wind_is_an_updraft_the_thrust_gives_way_to():
    veh = fb.closed_loop_vehicle(disturbances=("wind",))
    T = np.linspace(0, 30, 301)
    resp = fb.simulate(veh, T, inputs=[0, 0, 0, 0, 0, 0, 1.0], initial_state=np.zeros(12))
    # at rest the drag pushes up with k_z w^2; the altitude PD (3.35)-(3.36) takes it off the
    # thrust with u1~ = k1z e_z = -k_z w^2, so the vehicle rises by k_z w^2 / k1z
    e_z = P.k_aer_z * 1.0**2 / GAINS.k1z
    assert resp.outputs[2, -1] == pytest.approx(e_z, rel=1e-6)


def test_zero_wind_is_bit_identical_to_still_air():
    still = fb.run_formation(correction=True)
    calm = fb.run_formation(correction=True, disturbances={"wind": fb.WindSettings()})
    assert calm.metrics["J_total"] == still.metrics["J_total"]
    names = still.response.output_labels
    assert calm.response.output_labels == names
    np.testing.assert_array_equal(calm.response.outputs, still.response.outputs)
    assert [b.name for b in calm.diagram.blocks if b.name.startswith("wind")] == [
        f"wind{i}" for i in range(1, 7)
    ]


def test_a_formation_in_constant_wind_is_blown_downwind_by_the_same_offset():
    theta, offset = _tilt_and_offset(1.0)
    run = fb.run_formation(
        trajectory="hover",
        duration=40.0,
        disturbances={"wind": fb.WindSettings(mean=(1.0, 0.0, 0.0))},
    )
    for i in range(1, 7):
        err = signal(run.response, f"r{i}", 3)[:, -1] - signal(run.response, f"rd{i}", 3)[:, -1]
        np.testing.assert_allclose(err, [offset, 0.0, 0.0], atol=1e-6)


def test_gusts_have_the_stated_variance_spectrum_and_seed():
    settings = fb.WindSettings(mean=(2.0, -1.0, 0.0), gust_rms=0.5, gust_time=2.0, seed=4)
    omega, amplitude, phase = settings.gusts(vehicle=3)
    assert np.sum(amplitude**2) / 2 == pytest.approx(0.25, rel=1e-12)  # rms^2 exactly
    # autocorrelation of the sines against the first-order (Dryden-like) spectrum's e^(-tau/T)
    for tau in (0.25, 0.5, 1.0, 2.0, 4.0):
        r = np.sum(amplitude**2 / 2 * np.cos(omega * tau)) / 0.25
        assert r == pytest.approx(np.exp(-tau / 2.0), abs=0.012)
    block = fb.wind_disturbance(settings, vehicle=3)
    t = np.arange(0.0, 4000.0, 0.25)
    w = np.array([block.output(tk, [], []) for tk in t[::8]]).T
    np.testing.assert_allclose(w.mean(axis=1), settings.mean, atol=0.05)
    np.testing.assert_allclose(w.std(axis=1), 0.5, rtol=0.08)
    # the block evaluates exactly the sines of gusts()
    tk = 12.3
    expected = np.asarray(settings.mean) + (amplitude * np.sin(omega * tk + phase)).sum(axis=1)
    np.testing.assert_allclose(block.output(tk, [], []), expected, rtol=1e-12)
    other = fb.wind_disturbance(settings, vehicle=4)
    again = fb.wind_disturbance(settings, vehicle=3)
    assert not np.allclose(other.output(tk, [], []), block.output(tk, [], []))
    np.testing.assert_array_equal(again.output(tk, [], []), block.output(tk, [], []))


def test_bad_wind_is_a_clear_error():
    with pytest.raises(
        ValueError, match=r"WindSettings.gust_rms = -0.1: must be zero or positive"
    ):
        fb.WindSettings(gust_rms=-0.1)
    with pytest.raises(ValueError, match=r"WindSettings.mean .* 3 finite numbers"):
        fb.WindSettings(mean=(1.0, 2.0))
    with pytest.raises(ValueError, match=r"disturbances = \['rain'\].*\['wind'\]"):
        fb.formation_diagram(disturbances={"rain": fb.WindSettings()})
    with pytest.raises(ValueError, match=r"lacking \['wind\[0\]', 'wind\[1\]', 'wind\[2\]'\]"):
        fb.formation_diagram(
            disturbances={"wind": fb.WindSettings()},
            vehicle_factory=lambda i, name: fb.closed_loop_vehicle(name=name),
        )


def test_the_wind_table_of_a_scenario():
    scenario = Scenario.from_dict({"wind": {"mean": [1.0, 0.0, 0.0], "gust_rms": 0.2}})
    wind = fb.WindSettings(mean=(1.0, 0.0, 0.0), gust_rms=0.2)
    assert scenario.wind.build() == wind
    assert scenario.formation_kwargs()["disturbances"] == {"wind": wind}
    assert Scenario.from_dict(scenario.to_dict()) == scenario
    assert Scenario.from_dict({}).wind is None
    assert "disturbances" not in Scenario.from_dict({}).formation_kwargs()
    with pytest.raises(ScenarioError, match=r"wind.gust_time: must be positive, got 0"):
        Scenario.from_dict({"wind": {"gust_time": 0}})
    with pytest.raises(ScenarioError, match=r"wind.speed: unknown key"):
        Scenario.from_dict({"wind": {"speed": 3.0}})
    with pytest.raises(ScenarioError, match=r"wind.mean: .*3 items"):
        Scenario.from_dict({"wind": {"mean": [1.0, 2.0]}})
