"""Numerical stability of a run: the step check at the start and the growth bound.

:class:`_StepCheck` refuses, before the first step, a step past the method's
stability limit for the linearization at the start (a norm bound first, the
fastest eigenvalues when it proves nothing); :func:`_diverged` finds the first
state that became non-finite or grew past the growth bound while the run goes.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from formation_blocks.core.linearization import ct_vector
from formation_blocks.engine.ctforms import _inputs
from formation_blocks.engine.outcome import SimulationError

__all__ = ["MAX_GROWTH", "ERROR_TOL"]

ERROR_TOL = 5e-2
"""Largest integration error per step the run accepts, relative to each state's size over
the run: an output interval's error (step doubling, :meth:`_StepCheck._check_error`)
divided by its number of steps."""
STILL_TOL = 1e-3
"""A rate that would move a state by this part of its size in one output interval, while
the state stands still, is a spurious fixed point (:meth:`_StepCheck._check_error`)."""
ERROR_FLOOR = 1e-2
"""A state's range counts as at least this part of the largest range of the run's states
(a rate that barely moves is measured against the motion, not against its own range)."""
ERROR_BUDGET = 0.04
"""Part of a run's steps the error check may take again at half the step (each checked
interval costs twice its steps); at least :data:`ERROR_MIN_CHECKS` intervals, and
always the last."""
COMPILED_COST = 7.0
"""How many compiled steps one interpreted step of the check costs, when the run's
intervals are compiled C (the thesis run: 120 us against 17 us)."""
ERROR_MIN_CHECKS = 3
"""Fewest output intervals checked."""

MAX_GROWTH = 1e12
"""A state larger than this times the largest initial state or input (at
least 1) ends the run with :class:`SimulationError`: divergence is caught long
before inf."""
STEP_CHECK_STATES = 2000
"""Largest model whose start linearization is checked against the step."""
RK4_STABLE_RADIUS = 2.6
"""RK4 keeps |R(z)| <= 1 on the half-disc |z| <= this, Re z <= 0 (the largest such
radius is 2.6156): a step whose every eigenvalue has |lambda dt| <= it is within the
limit for every stable mode, which a norm of the Jacobian proves without an eigenvalue."""


def growth_bound(max_growth, check_finite: bool, x0, U) -> float | None:
    """The largest magnitude a state may reach: ``max_growth`` times the largest initial
    state or input (at least 1); None when nothing is watched.

    Raises
    ------
    ValueError
        If ``max_growth`` is neither None nor a positive finite number (a NaN bound
        would pass every state: refused, not switched off).
    """
    if max_growth is not None and not (
        isinstance(max_growth, int | float | np.number)
        and not isinstance(max_growth, bool)
        and math.isfinite(max_growth)
        and max_growth > 0
    ):
        raise ValueError(
            f"max_growth = {max_growth!r}: give a positive finite factor, or None to "
            "switch the growth bound off"
        )
    if not check_finite or max_growth is None:
        return None
    scale = max(1.0, float(np.max(np.abs(x0), initial=0.0)),
                float(np.max(np.abs(U), initial=0.0)))  # fmt: skip
    return min(max_growth * scale, np.finfo(float).max)  # past it: non-finite


def _diverged(block: np.ndarray, bound, max_growth):
    """First column of ``block`` that is non-finite or past ``bound``, and why (None, "").

    The usual answer (all finite, within the bound) comes from the column maxima and
    minima: reductions, with no temporary of the block's size (a swarm chunk is
    50 x 18 000 values read through a transposed view: ``isfinite``, ``where`` and
    ``abs`` of it cost a fresh 7 MB array each, 5 % of an n = 1000 run in page clearing).
    NaN propagates through both, inf shows in one of them, and for finite columns
    max |x| = max(|max x|, |min x|).
    """
    if block.size:
        hi, lo = block.max(axis=0), block.min(axis=0)
        if np.all(np.isfinite(hi)) and np.all(np.isfinite(lo)):
            if bound is None or not np.any(np.maximum(np.abs(hi), np.abs(lo)) > bound):
                return None, ""
    finite = np.all(np.isfinite(block), axis=0)
    grown = (
        np.max(np.abs(np.where(np.isfinite(block), block, 0.0)), axis=0, initial=0.0) > bound
        if bound is not None
        else np.zeros(block.shape[1], dtype=bool)
    )
    if np.all(finite) and not np.any(grown):
        return None, ""
    bad = int(np.argmax(~finite | grown))
    if not finite[bad]:
        return bad, "became non-finite"
    return bad, f"grew past {bound:.3g} ({max_growth:g} x the largest initial state or input)"


def _fastest_modes(J: ca.DM, n: int, k: int = 8):
    """The ``k`` largest-magnitude eigenvalues (and vectors) of a sparse Jacobian.

    ARPACK on the sparse matrix: milliseconds even for a thousand states,
    where a dense ``eig`` takes seconds. Small matrices are solved densely.
    """
    import scipy.sparse as sparse
    import scipy.sparse.linalg as sla

    sp_ = J.sparsity()
    colind, row = sp_.get_ccs()
    A = sparse.csc_matrix((np.asarray(J.nonzeros(), dtype=float), row, colind), shape=(n, n))
    if A.nnz == 0:
        return np.zeros(0, dtype=complex), np.zeros((n, 0))
    if not np.all(np.isfinite(A.data)):
        return None, None
    if n <= 3 * k + 2:
        return np.linalg.eig(A.toarray())
    try:
        v0 = np.random.default_rng(0).standard_normal(n)  # ARPACK's own start is random:
        return sla.eigs(A, k=k, which="LM", tol=1e-6, maxiter=20 * n, v0=v0)  # same answer
    except (sla.ArpackNoConvergence, sla.ArpackError):
        return np.linalg.eig(A.toarray())  # not converged: the dense answer, not a pass


DENSE_BALANCING = 500
"""Largest Jacobian balanced by LAPACK on its dense form; larger ones by sparse sweeps
(:func:`_balancing`), with no n x n array (n = 100 vehicles: 1812 states, 26 MB dense)."""
BALANCING_SWEEPS = 50
"""Most sweeps of the sparse balancing (:func:`_balancing`); it stops when none moves."""


def _jacobian_x(blk, nstates: int, ninputs: int, nparams: int) -> ca.Function:
    """``(t, x, u, p) -> df/dx`` of a block's right-hand side, built once per structure.

    An SX right-hand side (a compiled model's) is differentiated as SX: the sparse
    Jacobian by CasADi's coloured sweeps over the scalar graph (n = 100 vehicles,
    1812 states: 0.8 s, against 3.7 s through MX and an expansion); an MX one as MX,
    expanded when it can be.
    """
    rhs = blk.update_p
    if rhs.is_a("SXFunction"):
        t, x = ca.SX.sym("t"), ca.SX.sym("x", nstates)
        u, p = ca.SX.sym("u", ninputs), ca.SX.sym("p", nparams)
        return ca.Function("jac_x", [t, x, u, p], [ca.jacobian(rhs(t, x, u, p), x)])
    t, x = ca.MX.sym("t"), ca.MX.sym("x", nstates)
    u, p = ca.MX.sym("u", ninputs), ca.MX.sym("p", nparams)
    jac = ca.Function("jac_x", [t, x, u, p], [ca.jacobian(rhs(t, x, u, p), x)])
    if blk.compiled:
        try:
            jac = jac.expand()
        except RuntimeError:
            pass
    return jac


def _balancing(J: ca.DM, a, row, col, n: int) -> np.ndarray:
    """Diagonal scaling D (powers of 2) that balances the rows and columns of ``J``.

    Small Jacobians: LAPACK's (``scipy.linalg.matrix_balance``) on the dense matrix.
    Larger: sweeps of Osborne's iteration on the nonzeros ``a`` (|values| at ``row``,
    ``col``), every state at once: d_i times the power of 2 nearest (r_i / c_i)^(1/4),
    r_i and c_i the off-diagonal sums of row and column i of D^-1 |J| D (half
    Osborne's sqrt: both ends of a coupling move, so a full step would overshoot),
    keeping the D of the smallest ||D^-1 J D||_inf seen.
    Any D > 0 gives a valid bound (:meth:`_StepCheck._within_stable_disc`); a better
    balanced one only proves more.
    """
    if n <= DENSE_BALANCING:
        import scipy.linalg

        return scipy.linalg.matrix_balance(J.full(), permute=False, separate=True)[1][0]
    off = row != col
    scale = np.ones(n)
    best, best_norm = scale, _balanced_norm(a, row, col, scale, n)
    a_off, r_off, c_off = a[off], row[off], col[off]
    for _ in range(BALANCING_SWEEPS):
        scaled = a_off * scale[c_off] / scale[r_off]
        r = np.bincount(r_off, scaled, minlength=n)
        c = np.bincount(c_off, scaled, minlength=n)
        live = (r > 0) & (c > 0)
        step = np.ones(n)
        step[live] = np.exp2(np.round(0.25 * np.log2(r[live] / c[live])))
        if np.all(step == 1.0):
            break
        scale = scale * step
        norm = _balanced_norm(a, row, col, scale, n)
        if norm < best_norm:
            best, best_norm = scale, norm
    return best


def _balanced_norm(a, row, col, scale, n: int) -> float:
    """||D^-1 A D||_inf of a sparse A given as |values| ``a`` at (``row``, ``col``), D = diag(scale)."""
    return float(np.bincount(row, a * scale[col] / scale[row], minlength=n).max())


def _amplification(z, method: str):
    """Growth factor R(z) of one step for dx/dt = lambda x, z = lambda dt."""
    if method == "rk4":
        return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24
    return 1 + z


def _stable_step(lam: complex, method: str) -> float:
    """The largest dt with |R(lambda dt)| <= 1 (bisection from the origin)."""
    lo, hi = 0.0, 1.0 / abs(lam)
    while abs(_amplification(lam * hi, method)) <= 1.0 and hi < 1e6:
        hi *= 2
    for _ in range(60):
        mid = (lo + hi) / 2
        if abs(_amplification(lam * mid, method)) <= 1.0:
            lo = mid
        else:
            hi = mid
    return lo


class _StepCheck:
    """The step check at the start of a run (mixed into ``CompiledModel``)."""

    def check_step(
        self, timepts, params=None, initial_state=None, inputs=None, method="rk4", dt=None
    ) -> None:
        """The check :meth:`simulate` makes before its first step, alone.

        Parameters
        ----------
        timepts, params, initial_state, inputs, method, dt
            As for :meth:`simulate` (``params`` a dict or a parameter vector).

        Raises
        ------
        SimulationError
            The message :meth:`simulate` would raise for a step past the
            method's stability limit at the start (:meth:`_check_step`).
        """
        timepts, grid = self._time_grid(timepts, dt, method, integrate=False)
        x0 = ct_vector(
            0.0 if initial_state is None else initial_state, self.nstates, "initial_state", "X0"
        )
        U = _inputs(inputs, self.ninputs, timepts.size)
        self._check_step(float(timepts[0]), x0, U[:, 0], self._P(params), grid.step, method)

    def _check_step(self, t0, x0, u0, P, dt: float, method: str) -> None:
        """Refuse a step past the method's stability limit for the linearization at the start.

        The fastest eigenvalues of df/dx at ``(t0, x0, u0)`` (the eight of
        largest magnitude, sparse ARPACK) that are stable in continuous time
        (Re < 0) must map into the method's stability region (|R(lambda dt)|
        <= 1, R the RK4 or Euler amplification factor); otherwise the run
        would grow only because of the integration.
        Skipped for models with more than :data:`STEP_CHECK_STATES` states
        (the growth bound still watches those).
        """
        if not self.nstates or self.nstates > STEP_CHECK_STATES:
            return
        jac = self._state_jacobian()
        if jac is None:
            return
        try:
            J = jac(t0, x0, u0, P)
        except RuntimeError:
            return  # a model that cannot be differentiated here: the growth bound watches it
        with np.errstate(all="ignore"):  # overflow is looked for below, and refused
            if method == "rk4" and self._within_stable_disc(J, dt):
                return
            self._cache["step_check_eigs"] = self._cache.get("step_check_eigs", 0) + 1
            lam, vec = _fastest_modes(J, self.nstates)
            if lam is not None and np.all(np.isfinite(lam)):
                amp = np.abs(_amplification(lam * dt, method))
        if lam is None or not np.all(np.isfinite(lam)):
            self._refuse_linearization(J, t0, dt)
        stable = lam.real < -1e-9 * np.maximum(1.0, np.abs(lam))
        if not np.any(stable):
            return
        bad = stable & ~(amp <= 1.0 + 1e-9)  # an overflowed amplification (inf, NaN) is bad
        if not np.any(bad):
            return
        worst = int(np.argmax(np.where(bad, np.abs(lam), -1.0)))
        limit = min(_stable_step(l, method) for l in lam[bad])
        factor = f"{amp[worst]:.4g}" if np.isfinite(amp[worst]) else "past 1e308 (it overflows)"
        state = self.state_labels[int(np.argmax(np.abs(vec[:, worst])))]
        raise SimulationError(
            f"{self.name}: dt = {dt:g} s is past the stability limit of {method} for the "
            f"linearization at t = {t0:g} s: its eigenvalue {complex(lam[worst]):.4g} (mostly "
            f"{state}) gives an amplification of {factor} per step, so the run would "
            f"diverge numerically. Use dt <= {0.9 * limit:.3g} s (the limit is {limit:.3g} s), "
            "or check the parameters (a gain that large makes the model stiff).",
            response=None,
            time=t0,
            state=state,
        )

    def _refuse_linearization(self, J: ca.DM, t0: float, dt: float) -> None:
        """The step check could not be made (df/dx or its eigenvalues not finite): refuse."""
        values = np.asarray(J.full(), dtype=float)
        with np.errstate(all="ignore"):
            bad = np.argwhere(~np.isfinite(values))
            where = (
                bad[0] if bad.size else np.unravel_index(np.argmax(np.abs(values)), values.shape)
            )
        state = self.state_labels[int(where[1])] if self.nstates else "-"
        raise SimulationError(
            f"{self.name}: the step check of dt = {dt:g} s cannot be made at t = {t0:g} s: "
            f"the linearization df/dx (d/d{state} = {values[tuple(where)]:.3g}) or its "
            "eigenvalues are not finite numbers, so the run could not be shown to be "
            "stable; check the parameters (a value that large overflows the model's "
            "arithmetic)",
            response=None,
            time=t0,
            state=state,
        )

    def _state_jacobian(self) -> ca.Function | None:
        """``(t, x, u, p) -> df/dx`` for the step check, None for a model without one.

        Built once per structure (the model's cache is its structure's,
        :func:`~formation_blocks.engine.model.compile_model`): SX differentiation of
        the SX right-hand side where the model has one (:func:`_jacobian_x`).
        Compiled C (:mod:`formation_blocks.engine.codegen.cstep`) once the model's step is: loaded
        from the cache while the step is, built when the step is built (interpreted, it
        is paid once a run of a sweep).
        """
        jac = self._cache.get("jac_x")
        if jac is None:
            exact = self._cache.get("exact_block")
            blk = exact() if exact is not None else self.block
            if blk.update_p is None:
                return None
            self._cache["jac_x"] = jac = _jacobian_x(blk, self.nstates, self.ninputs, self.nparams)
        mode = self._cache.get("cstep", False)
        if not mode or not self._cache.get("cstep_used"):  # C only beside a compiled step
            return jac
        want = "build" if self._compiled_step_hot() else "load"
        if ("jac_x", want) not in self._cache:
            from formation_blocks.engine.codegen.cstep import compiled_step

            self._cache[("jac_x", want)] = compiled_step(
                jac, self.block.param_default, build=want == "build"
            )
        for compiled in (self._cache.get(("jac_x", "build")), self._cache[("jac_x", want)]):
            if compiled is not None:
                return compiled
        return jac

    def _within_stable_disc(self, J: ca.DM, dt: float) -> bool:
        """Whether every eigenvalue of ``J`` has |lambda dt| <= :data:`RK4_STABLE_RADIUS`.

        The spectral radius is at most ||D^-1 J D||_inf for any diagonal D > 0.
        D is a balancing (powers of 2, so the scaling is exact; :func:`_balancing`) of
        the first Jacobian checked, kept for the model's later checks and computed
        again for a Jacobian it does not prove (thesis: ||J||_inf dt = 9.3, balanced
        1.8, the fastest eigenvalue -1/dt). True proves the check passes; False proves
        nothing, and the eigenvalues decide (:meth:`_check_step`).
        """
        n = self.nstates
        colind, row = J.sparsity().get_ccs()
        a = np.abs(np.asarray(J.nonzeros(), dtype=float))
        if not a.size or not np.all(np.isfinite(a)):
            return False
        row = np.asarray(row, dtype=np.intp)
        col = np.repeat(np.arange(n), np.diff(colind))
        limit = RK4_STABLE_RADIUS / dt
        kept = self._cache.get("step_check_scale")
        if kept is not None and _balanced_norm(a, row, col, kept, n) <= limit:
            return True
        scale = _balancing(J, a, row, col, n)
        if not (np.all(np.isfinite(scale)) and np.all(scale > 0)):
            return False  # a scaling that over- or underflowed proves nothing
        self._cache["step_check_scale"] = scale
        return bool(_balanced_norm(a, row, col, scale, n) <= limit)

    def _check_error(
        self, timepts, X, U, P, dt: float, method: str, fast=None
    ) -> SimulationError | None:
        """Refuse a run whose integration is inaccurate somewhere, not only at t0.

        Output intervals evenly spread over the run, as many as
        :data:`ERROR_BUDGET` affords (and always the last, where a run that settles
        spuriously shows), are looked at twice:

        - step doubling: integrated again from its stored start at half the step
          (the difference times 16/15 estimates the error of the run's step); an
          error per step above :data:`ERROR_TOL` of a state's size is inaccurate;
        - standing still, in the last interval (where a run that settles on a
          spurious fixed point of the method shows; RK4 has them once a step is
          too long for the local dynamics): a state whose rate, the same at
          both ends of the interval, would move it by :data:`STILL_TOL` of its
          size, but which moved less than a hundredth of that
          (:meth:`_standing_still`).

        A state's size is its largest magnitude over the run, at least
        :data:`ERROR_FLOOR` of the largest of all. A finding counts when the
        interval after it (before it, for the last) shows one too: a kink of the
        model (a QP switching) spoils one interval and is no fault of the step.
        Where the largest error is a tenth of that or more, the start check is
        made again there (:meth:`_suspect`). Returns the :class:`SimulationError`
        to raise, naming the time, the state and a step that passes the same
        checks there, else None. Models with
        sampled blocks and discrete time are not checked (they jump by design).
        ``fast``: the run's ``(step, ticks, steps, mode, compiled)`` when it
        integrated one function per output interval (its stored ends are the
        one-step results; ``compiled``: its interval was C, so fewer intervals are
        checked, :data:`COMPILED_COST`).
        """
        n_int = timepts.size - 1
        if not self.nstates or self.block.step_p is not None or self.timebase or n_int < 1:
            return None
        compiled = fast is not None and len(fast) > 4 and fast[4]
        afford = ERROR_BUDGET * n_int / 2 / (COMPILED_COST if compiled else 1.0)
        count = min(n_int, max(ERROR_MIN_CHECKS, int(afford)))
        picks = np.unique(np.r_[np.linspace(0, n_int - 1, count), n_int - 1])
        picks = picks.astype(int)
        scale = np.max(np.abs(X), axis=1)  # each state's size over the run, but at least
        scale = np.maximum(scale, ERROR_FLOOR * max(float(np.max(scale)), 1e-300))  # a part

        def findings(at):
            """Per interval: (relative error, standing-still measure), states x intervals."""
            span = timepts[at + 1] - timepts[at]
            if fast is not None:  # the run's own interval against it at half the step
                err = self._fast_errors(fast, at, timepts, X, U, P, method)
                err = err / (fast[1] * fast[2])  # per step
            else:
                err = self._interval_errors(at, timepts, X, U, P, dt, method)
                err = err / np.maximum(1, np.ceil(span / dt - 1e-9))
            still = np.zeros(err.shape, dtype=bool)
            last = at == at.max(initial=-1)  # where a spurious rest shows: the run's end
            if at.max(initial=-1) >= n_int - 2:
                still[:, last] = self._standing_still(at[last], timepts, X, U, P, scale)
            return err / scale[:, None], still

        def bad(found):
            rel, still = found
            return ~(np.max(rel, axis=0, initial=0.0) <= ERROR_TOL) | np.any(still, axis=0)

        found = findings(picks)
        flagged = np.flatnonzero(bad(found))
        if flagged.size and n_int > 1:
            nearby = np.where(picks[flagged] + 1 < n_int, picks[flagged] + 1, picks[flagged] - 1)
            flagged = flagged[bad(findings(nearby))]  # the finding persists
        if not flagged.size:
            return self._suspect(found[0], picks, timepts, X, U, P, dt, method)
        first = int(flagged[0])  # the first interval found inaccurate
        k = int(picks[first])
        rel, still = found[0][:, first], found[1][:, first]
        row = np.where(np.isfinite(rel), rel, np.inf)
        i = (
            int(np.argmax(row))
            if not np.any(still) or row.max() > ERROR_TOL
            else int(np.argmax(still))
        )
        state = self.state_labels[i]
        what = (
            f"one {method} step of dt = {dt:g} s and two of half that disagree by "
            f"{row[i]:.3g} of the size of {state} (accepted: {ERROR_TOL:g})"
            if row[i] > ERROR_TOL
            else f"{state} stands still under the {method} step of dt = {dt:g} s while its "
            "rate is not zero (a spurious fixed point of the method)"
        )
        better = self._step_that_works(k, timepts, X, U, P, dt, method, scale)
        advice = (
            f"use dt <= {better:.3g} s (the run passes these checks with it)"
            if better is not None
            else "no step down to 1/64 of it passes: check the model"
        )
        return SimulationError(
            f"{self.name}: the integration is inaccurate at t = {timepts[k]:.4g} s: {what}, "
            f"so the run has become stiff or the step is too long there; {advice}, or "
            "pass check_error=False to accept the run as it is.",
            response=None,
            time=float(timepts[k]),
            state=state,
        )

    def _suspect(self, rel, picks, timepts, X, U, P, dt, method) -> SimulationError | None:
        """The step check (:meth:`_check_step`) at the start of the picked interval with
        the largest error, when that error is a tenth of :data:`ERROR_TOL` or more: a step
        past the stability limit of the dynamics there (a loop that left saturation)
        can keep a run bounded and its error moderate, oscillating where it should rest."""
        worst = np.max(rel, axis=0, initial=0.0)
        if not worst.size or not worst.max() >= ERROR_TOL / 10:
            return None
        k = int(picks[int(np.argmax(worst))])
        try:
            self._check_step(float(timepts[k]), X[:, k], U[:, k], P, dt, method)
        except SimulationError as err:
            return err
        return None

    def _standing_still(self, at, timepts, X, U, P, scale) -> np.ndarray:
        """States x intervals: True where a state stands on a spurious fixed point.

        Its rate would move it by :data:`STILL_TOL` of its size or more over the
        interval, it moved less than a hundredth of that, and its rate at the end
        is the one at the start (within a tenth): a rate that reverses within the
        interval (a turning point) also moves a state little, but changes. One
        mapped evaluation of the right-hand side at both ends.
        """
        ends = np.concatenate([at, at + 1])
        key = ("error_check_rates", ends.size)
        if key not in self._cache:
            self._cache[key] = self.block.update_p.map(int(ends.size))
        try:
            rate = self._cache[key](timepts[ends], X[:, ends], U[:, ends], P)
        except RuntimeError:
            return np.zeros((self.nstates, at.size), dtype=bool)
        rate = np.asarray(rate).reshape(self.nstates, ends.size)
        start, end = rate[:, : at.size], rate[:, at.size :]
        would = np.abs(start) * (timepts[at + 1] - timepts[at])
        moved = np.abs(X[:, at + 1] - X[:, at])
        with np.errstate(invalid="ignore"):
            same = np.abs(end - start) <= 0.1 * np.abs(start)
            return (would >= STILL_TOL * scale[:, None]) & (moved < 0.01 * would) & same

    def _interval_errors(self, picks, timepts, X, U, P, dt, method, halvings: int = 0):
        """|x(h) - x(h/2)| * 16/15 at the end of each picked interval, from its stored start.

        ``h`` is the largest step of at most ``dt / 2**halvings`` that divides the
        interval; both integrations use the general grid's step
        (:meth:`_tick_var`), all picked intervals in one mapped call each.
        """
        fun = self._tick_var(method)
        t0, t1 = timepts[picks], timepts[picks + 1]
        span = t1 - t0
        steps = np.maximum(1, np.ceil(span / (dt / 2**halvings) - 1e-9)).astype(int)
        ends = []
        for factor in (1, 2):
            out = np.empty((self.nstates, picks.size))
            for n in np.unique(steps):
                mine = np.flatnonzero(steps == n)
                count = int(n * factor)
                h = np.repeat(span[mine] / count, count)
                t = np.concatenate([t0[i] + span[i] / count * np.arange(count) for i in mine])
                D = self._step_data(t, h, timepts, U)  # interval after interval
                key = ("error_check", fun, count, mine.size)
                if key not in self._cache:
                    chain = self._chunk(fun, count)  # (x0, d, P) -> the states after each step
                    self._cache[key] = chain.map(int(mine.size))
                try:
                    res = self._cache[key](X[:, picks[mine]], D, P)
                except RuntimeError:  # the model raised off the run's own grid: no estimate
                    res = np.full((self.nstates, mine.size * count), np.nan)
                res = np.asarray(res).reshape(self.nstates, mine.size * count)
                out[:, mine] = res[:, count - 1 :: count]  # each interval's last state
            ends.append(out)
        return np.abs(ends[0] - ends[1]) * (16.0 / 15.0 if method == "rk4" else 2.0)

    def _fast_errors(self, fast, picks, timepts, X, U, P, method):
        """:meth:`_interval_errors` for a run of one function per output interval: its
        stored ends against the same interval at half the step, in one mapped call."""
        step, ticks, steps = fast[:3]
        key = ("error_check_half", step, ticks, steps, method, picks.size)
        if key not in self._cache:  # interpreted: no C library of its own
            plain = steps == 1 and self._split() is None  # a swarm has its own interval
            half = (self._check_interval(step / 2, 2 * ticks, method) if plain
                    else self._integrator(step / 2, 2 * ticks, steps, method))  # fmt: skip
            self._cache[key] = half.map(int(picks.size))
        try:
            end = self._cache[key](X[:, picks], timepts[picks], U[:, picks], U[:, picks + 1], P)
            end = end[0] if isinstance(end, tuple | list) else end
        except RuntimeError:  # the model raised off the run's own grid: no estimate
            return np.full((self.nstates, picks.size), np.nan)
        end = np.asarray(end).reshape(self.nstates, picks.size)
        return np.abs(X[:, picks + 1] - end) * (16.0 / 15.0 if method == "rk4" else 2.0)

    def _step_that_works(self, k, timepts, X, U, P, dt, method, scale) -> float | None:
        """The largest ``dt / 2**j`` (j <= 6) with which the whole run passes these checks.

        A candidate must first pass the step doubling at interval ``k`` and the start
        check there (cheap), then the run is made again with it (only a refused run
        pays this; the checks of those runs suggest nothing themselves).
        """
        if self._cache.get(("suggesting",)):
            return None
        picks = np.array([k])
        span = timepts[k + 1] - timepts[k]
        self._cache[("suggesting",)] = True
        try:
            for j in range(1, 7):
                err = self._interval_errors(picks, timepts, X, U, P, dt, method, halvings=j)
                n = np.ceil(span / (dt / 2**j) - 1e-9)
                if not (np.all(np.isfinite(err)) and np.max(err[:, 0] / scale) / n <= ERROR_TOL):
                    continue
                step = float(span / n)
                try:
                    self._check_step(float(timepts[k]), X[:, k], U[:, k], P, step, method)
                    self.simulate(timepts, U, X[:, 0], method=method, dt=step, params=P)
                except SimulationError:
                    continue
                return step
        finally:
            self._cache.pop(("suggesting",), None)
        return None
