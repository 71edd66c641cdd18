"""python-control's calling forms: inputs stacked as ``ct`` stacks them, its keyword
aliases, and the response at ``t_eval``.
"""

from __future__ import annotations

import warnings

import numpy as np

from formation_blocks.engine.grid import _timepts
from formation_blocks.engine.outcome import response

__all__: list[str] = []


def _inputs(inputs, nu: int, npts: int) -> np.ndarray:
    U = _input_array(inputs, nu, npts)
    if not np.all(np.isfinite(U)):
        bad = np.argwhere(~np.isfinite(U))[0]
        raise ValueError(
            f"inputs must be finite: input {int(bad[0])} at time point {int(bad[1])} is "
            f"{U[tuple(bad)]} (a NaN would pass through the limits as a plausible number)"
        )
    return U


def _input_array(inputs, nu: int, npts: int) -> np.ndarray:
    if nu == 0:
        return np.zeros((0, npts))
    if inputs is None:
        return np.zeros((nu, npts))
    if isinstance(inputs, tuple | list) and len(inputs) != npts:
        inputs = _stacked(inputs, npts)  # python-control's [U[0], 0, 1], [Xd, Ud]
    try:
        U = np.asarray(inputs, dtype=float)
    except (TypeError, ValueError):
        raise TypeError(f"inputs must be numbers, got {type(inputs).__name__}") from None
    if U.ndim == 0:
        return np.full((nu, npts), float(U))
    if U.ndim == 1:
        if U.size == nu:
            return np.repeat(U[:, None], npts, axis=1)
        if nu == 1 and U.size == npts:
            return U[None, :]
    if U.shape == (nu, npts):
        return U
    raise ValueError(
        f"inputs must be a scalar, {nu} values, or an array ({nu}, {npts}); got shape {U.shape}"
    )


def _stacked(parts, npts: int) -> np.ndarray:
    """A list of inputs as ``ct.input_output_response`` stacks it: each element a scalar
    or a vector (one value per signal, held) or a signal over the time points."""
    rows = []
    for i, part in enumerate(parts):
        try:
            u = np.asarray(part, dtype=float)
        except (TypeError, ValueError):
            raise TypeError(f"inputs[{i}] must be numbers, got {part!r}") from None
        if u.ndim == 0 or (u.ndim == 1 and u.shape[0] != npts):
            u = np.outer(u, np.ones(npts))
        elif not (u.ndim == 1 or (u.ndim == 2 and u.shape[1] == npts)):
            raise ValueError(
                f"inputs[{i}] has shape {u.shape}: give a scalar, one value per signal, or "
                f"a signal over the {npts} time points"
            )
        rows.append(u.reshape(-1, npts))
    return np.vstack(rows) if rows else np.zeros((0, npts))


_ALIASES = {  # python-control 0.10's (aliases, legacy names) of input_output_response
    "timepts": (("T",), ()),
    "inputs": (("U",), ("u",)),
    "initial_state": (("X0",), ("x0",)),
    "return_states": (("return_x",), ()),
    "evaluation_times": (("t_eval",), ()),
}
_DEFAULTS = {"timepts": None, "inputs": None, "initial_state": None, "return_states": False,
             "evaluation_times": "T"}  # fmt: skip
_SCIPY_METHODS = frozenset({"RK45", "RK23", "DOP853", "Radau", "BDF", "LSODA"})


def _ct_keywords(given: dict, kwargs: dict, method, solve_ivp_kwargs) -> dict:
    """python-control's keyword aliases resolved into ``given``; anything else refused."""
    scipy = kwargs.pop("solve_ivp_method", None)
    scipy_name = isinstance(method, str) and method in _SCIPY_METHODS
    if scipy is not None or solve_ivp_kwargs or scipy_name:
        what = (f"solve_ivp_method={scipy!r}" if scipy is not None else
                f"method={method!r}" if scipy_name else "solve_ivp_kwargs")  # fmt: skip
        raise ValueError(
            f"{what}: fb.simulate integrates with its own fixed step (method='rk4' or "
            "'euler', step dt), not SciPy's solve_ivp; for solve_ivp call "
            "ct.input_output_response with the same arguments"
        )
    for name, (aliases, legacy) in _ALIASES.items():
        for alias in legacy + aliases:
            if alias not in kwargs:
                continue
            if alias in legacy:
                warnings.warn(
                    f"alias `{alias}` is legacy name; use `{name}` instead",
                    PendingDeprecationWarning,
                    stacklevel=3,
                )
            value = kwargs.pop(alias)
            if not _is_default(given[name], _DEFAULTS[name]):
                raise TypeError(f"simulate() got {name} twice (also as {alias})")
            given[name] = value
    if kwargs:
        raise TypeError(f"simulate() got unexpected keyword(s) {', '.join(map(repr, kwargs))}")
    return given


def _is_default(value, default) -> bool:
    return value is default or (isinstance(value, str) and value == default)


def _at_times(model, run, timepts, inputs, initial_state, t_eval):
    """The response at ``t_eval``, the inputs defined on ``timepts`` (python-control's
    ``t_eval``): one run on both sets of times, reported at ``t_eval``."""
    if t_eval is None:
        raise ValueError(
            "evaluation_times=None asks for the solver's own time points; the engine "
            "steps on its own grid: give the times to report (or 'T' for timepts)"
        )
    T, _ = _timepts(timepts)
    t_eval = np.asarray(t_eval, dtype=float).reshape(-1)
    if t_eval.size < 1 or not np.all(np.isfinite(t_eval)) or np.any(np.diff(t_eval) <= 0):
        raise ValueError("evaluation_times must be finite, increasing times")
    if t_eval[0] < T[0] - 1e-12 or t_eval[-1] > T[-1] + 1e-12:
        raise ValueError(
            f"evaluation_times must lie within timepts [{T[0]:g}, {T[-1]:g}] s, got "
            f"[{t_eval[0]:g}, {t_eval[-1]:g}] s"
        )
    U = _inputs(inputs, model.ninputs, T.size)
    if model.timebase:  # discrete time: one update per reported instant, as python-control
        grid = t_eval
    else:
        grid = np.union1d(T, t_eval)
    Ug = (
        np.vstack([np.interp(grid, T, row) for row in U])
        if U.shape[0]
        else np.zeros((0, grid.size))
    )
    resp = run(grid, Ug, initial_state)
    pick = np.searchsorted(grid, t_eval)
    return response(model, t_eval, resp.y[:, pick], resp.x[:, pick], resp.u[:, pick],
                    resp.message, success=resp.success, params=resp.params)  # fmt: skip
