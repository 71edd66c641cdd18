"""Parameter reuse and plain-nlsys loops: the keys ``params_reuse`` and ``user_block_speed``
of ``formation-blocks bench`` (:mod:`formation_blocks.analysis.bench`).
"""

from __future__ import annotations

import time

import numpy as np

__all__ = ["params_reuse_benchmark", "user_block_speed_benchmark"]


def params_reuse_benchmark(sets: int = 50, duration: float = 12.0) -> dict:
    """``sets`` gain sets on one compiled thesis model (correction on).

    Per-run CPU time with new parameter values against a repeated run with
    the same values, and how many compiles the new values caused (0 after
    the first: the parameters are inputs of the compiled functions).
    """
    import formation_blocks as fb
    from formation_blocks.engine.model import compile_model, compile_stats

    diagram = fb.formation_diagram(correction=True)
    x0 = diagram.info["initial_state"]
    timepts = np.linspace(0.0, duration, int(round(duration / 0.01)) + 1)
    before = compile_stats()
    model = compile_model(diagram)
    model.simulate(timepts, initial_state=x0)
    rng = np.random.default_rng(9)
    gain_sets = [
        {"k1z": float(k1z), "kp": float(kp), "kd": float(kd), "kappa": float(kappa)}
        for k1z, kp, kd, kappa in zip(
            rng.uniform(60, 140, sets), rng.uniform(60, 140, sets), rng.uniform(10, 20, sets),
            rng.uniform(50, 150, sets), strict=True,
        )
    ]  # fmt: skip
    new, same, j_total = [], [], []
    for params in gain_sets:  # interleaved, so machine load hits both alike
        start = time.process_time()
        resp = model.simulate(timepts, initial_state=x0, params=params)
        new.append(time.process_time() - start)
        start = time.process_time()
        model.simulate(timepts, initial_state=x0)
        same.append(time.process_time() - start)
        j_total.append(float(fb.run_metrics(resp, warn=False)["J_total"]))
    after = compile_stats()
    return {
        "sets": sets,
        "per_run_new_params_s": float(np.mean(new)),
        "per_run_same_params_s": float(np.mean(same)),
        "ratio_new_over_same": float(np.mean(new) / np.mean(same)),
        "models_compiled": after["models"] - before["models"],
        "integrators_compiled": after["integrators"] - before["integrators"],
        "J_total_range": [min(j_total), max(j_total)],
        "target_ratio_max": 1.10,
    }


def _steering():
    """python-control examples/steering-gainsched.py, the kinematic car in closed loop."""
    import control as ct

    def vehicle_update(t, x, u, params):
        a, b, maxsteer = 1.5, 3.0, 0.5
        delta = np.clip(u[1], -maxsteer, maxsteer)
        alpha = np.arctan2(a * np.tan(delta), b)
        return np.array(
            [u[0] * np.cos(x[2] + alpha), u[0] * np.sin(x[2] + alpha), (u[0] / a) * np.sin(alpha)]
        )

    vehicle = ct.nlsys(vehicle_update, None, states=3, inputs=("v", "delta"),
                       outputs=("x", "y", "theta"), name="vehicle")  # fmt: skip

    def control_output(t, x, u, params):
        longpole, latpole = -2.0, -1.0
        xd, yd, thetad, vd, phid, xp, yp, thetap = u
        if vd != 0:  # the example's gain schedule: a branch on a signal value
            K = np.array([[-2 * longpole, 0, 0], [0, latpole**2 / vd, -2 * latpole]])
        else:
            K = np.array([[-2 * longpole, 0, 0], [0, 0, 0]])
        return np.array([vd, phid]) - K @ np.array([xp - xd, yp - yd, thetap - thetad])

    controller = ct.nlsys(None, control_output, name="controller",
                          inputs=("xd", "yd", "thetad", "vd", "phid", "x", "y", "theta"),
                          outputs=("v", "delta"))  # fmt: skip
    sys_ = ct.interconnect(
        (vehicle, controller),
        inplist=["controller.xd", "controller.yd", "controller.thetad", "controller.vd",
                 "controller.phid"],
        inputs=["xd", "yd", "thetad", "vd", "phid"],
        outlist=["vehicle.x", "vehicle.y", "vehicle.theta"],
        name="steering",
    )  # fmt: skip
    T = np.linspace(0, 5, 51)
    return sys_, T, np.vstack([10 * T, 0 * T, 0 * T, 10 + 0 * T, 0 * T]), [0.0, 1.0, 0.1]


def _cruise_pi():
    """python-control examples/cruise-control.py: vehicle and PI controller, both nlsys."""
    import control as ct

    def veh_update(t, x, u, params):
        v, throttle = x[0], np.clip(u[0], 0, 1)
        return [(320.0 * throttle - 0.5 * 1.3 * 0.32 * 2.4 * v * abs(v) - 156.8) / 1600.0]

    vehicle = ct.nlsys(veh_update, None, inputs=["u"], outputs=["v"], states=["v"],
                       name="vehicle")  # fmt: skip
    control = ct.nlsys(lambda t, x, u, p: [u[0] - u[1]],
                       lambda t, x, u, p: [0.5 * (u[0] - u[1]) + 0.1 * x[0]],
                       inputs=["v_ref", "v"], outputs=["u"], states=["z"], name="control")  # fmt: skip
    sys_ = ct.interconnect([vehicle, control], inplist="control.v_ref",
                           outlist=["vehicle.v", "control.u"], outputs=["v", "u"],
                           name="cruise_pi")  # fmt: skip
    T = np.linspace(0, 30, 301)
    return sys_, T, 20 + 0 * T, [19.5, 0.0]


def user_block_speed_benchmark(repeat: int = 3) -> dict:
    """Plain-nlsys loops, engine vs ``ct.input_output_response`` (ratio >= 1 wanted).

    Both get the same time points, inputs and start; python-control with its
    default solver settings, the engine with its default step. CPU time,
    best of ``repeat``; ``max_output_difference`` says how far apart they are.
    """
    import warnings

    import control as ct

    import formation_blocks as fb

    out = {}
    for name, build in (("steering", _steering), ("cruise_pi", _cruise_pi)):
        sys_, T, U, x0 = build()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "not CasADi-backed" notice
            fb.simulate(sys_, T, U, initial_state=x0)  # compile once
            t_eng, t_ct = [], []
            for _ in range(repeat):
                start = time.process_time()
                eng = fb.simulate(sys_, T, U, initial_state=x0)
                t_eng.append(time.process_time() - start)
                start = time.process_time()
                ref = ct.input_output_response(sys_, T, U, x0)
                t_ct.append(time.process_time() - start)
        out[name] = {
            "engine_s": min(t_eng),
            "ct_input_output_response_s": min(t_ct),
            "ratio_ct_over_engine": min(t_ct) / min(t_eng),
            "max_output_difference": float(np.max(np.abs(eng.outputs - ref.outputs))),
        }
    out["target_ratio_min"] = 1.0
    return out
