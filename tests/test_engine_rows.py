"""An output interval of several steps, its inputs written as rows, is RK4 on the
linearly interpolated inputs: checked against a plain NumPy RK4 of the same model."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

import formation_blocks as fb


@pytest.mark.parametrize("ticks", [2, 7])
def test_an_interval_of_several_steps_is_rk4_on_the_interpolated_inputs(ticks):
    upd = fb.make_function("forced_update", lambda t, x, u: ca.vertcat(
        x[1], -4 * x[0] - 0.3 * x[1] + u[0] * ca.cos(t) + u[1]), 2, 2)  # fmt: skip
    out = fb.make_function("forced_output", lambda t, x, u: x[0] + u[1], 2, 2)
    sys_ = fb.casadi_nlsys(upd, out, inputs=["a", "b"], outputs=["y"], states=["p", "v"],
                           name="forced")  # fmt: skip
    model = fb.compile_model(sys_, simd=False)
    span, t0 = 0.1, 0.37
    dt = span / ticks
    fun = model._integrator(dt, ticks, 1, "rk4")
    x0, u0, u1 = np.array([1.0, 0.2]), np.array([0.5, -1.0]), np.array([-2.0, 3.0])
    x_end, y0 = (np.asarray(v).reshape(-1) for v in fun(x0, t0, u0, u1, model.param_vector()))

    def f(t, x):
        u = u0 + (t - t0) / span * (u1 - u0)
        return np.array([x[1], -4 * x[0] - 0.3 * x[1] + u[0] * np.cos(t) + u[1]])

    x = x0.copy()
    for j in range(ticks):
        t = t0 + j * dt
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(x_end, x, rtol=1e-13, atol=1e-15)
    assert y0 == pytest.approx(x0[0] + u0[1], abs=1e-15)  # the outputs at the start
