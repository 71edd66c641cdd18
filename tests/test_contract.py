"""Contract of every block factory in formation_blocks.

A *block factory* is a public function of a ``formation_blocks`` module whose
return annotation is a python-control I/O system (``StateSpace`` results, i.e.
linearizations, excluded). Each one is discovered, built from
:data:`FACTORIES`, and must

* accept ``name=`` and use it;
* have named, unique signals (no generic ``u[0]``, ``y[0]``, ``x[0]``);
* have a CasADi definition (``symbolic_block``) that matches its python-control
  callbacks numerically at random points;
* (continuous-time, smooth blocks) have exact AD Jacobians equal to
  ``ct.linearize``'s finite differences.

A new factory whose arguments all have defaults needs nothing; one that needs
arguments gets one line in :data:`FACTORIES`, or the coverage test fails and
says so.
"""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from collections.abc import Callable
from dataclasses import dataclass, field

import control as ct
import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.core.adapt import symbolic_block
from formation_blocks.core.linearization import linearize


@dataclass(frozen=True)
class Spec:
    """How to build a factory for the contract."""

    kwargs: Callable[[], dict] = field(default=dict)
    """Arguments besides ``name`` (built lazily)."""
    linearize: bool = True
    """Check AD Jacobians against ``ct.linearize`` (continuous-time, no QP inside)."""


def _graph():
    from formation_blocks.blocks.graph import THESIS_TREE

    return THESIS_TREE


def _links():
    from formation_blocks.blocks.consensus import NetworkedLinks

    return NetworkedLinks(0.01)


def _network_link_args():
    from formation_blocks.network.model import LinkSettings, NetworkModel

    net = NetworkModel(seed=3)
    settings = LinkSettings(delay=(0, 2), loss=0.2)
    return {"network": net, "settings": settings, "stream": 1, "msg_size": 12,
            "outages": [(1.0, 2.0)]}  # fmt: skip


def _failure_gate_args():
    from formation_blocks.network.faults import VehicleFault

    return {"fault": VehicleFault(2, time=2.5, mode="fall"), "sample_period": 0.01}


# qualified factory name -> Spec. Add one line per new factory that needs arguments.
FACTORIES: dict[str, Spec] = {
    "formation_blocks.blocks.vehicle.quadrotor": Spec(),
    "formation_blocks.blocks.control.altitude_yaw_controller": Spec(),
    "formation_blocks.blocks.control.attitude_controller": Spec(),
    "formation_blocks.blocks.control.position_controller": Spec(),
    "formation_blocks.blocks.control.closed_loop_vehicle": Spec(),
    "formation_blocks.blocks.consensus.reference_consensus": Spec(
        lambda: {"r_rel": [1.0, -0.5, 0.2]}
    ),
    "formation_blocks.blocks.consensus.ideal_links": Spec(lambda: {"graph": _graph()}),
    "formation_blocks.blocks.consensus.link": Spec(lambda: {"links": _links()}, linearize=False),
    "formation_blocks.blocks.consensus.ideal_max_distance": Spec(lambda: {"n": 3}),
    "formation_blocks.blocks.consensus.max_distance_consensus": Spec(
        lambda: {"degree": 2, "hops": 3, "links": _links()}, linearize=False
    ),
    "formation_blocks.network.model.network_link": Spec(
        lambda: _network_link_args(), linearize=False
    ),
    "formation_blocks.network.model.neighbour_mixer": Spec(
        lambda: {"weights": [1.0, 1.0, 2.0]}, linearize=False
    ),
    "formation_blocks.network.faults.failure_gate": Spec(
        lambda: _failure_gate_args(), linearize=False
    ),
    "formation_blocks.network.faults.zeta_select": Spec(
        lambda: {"windows": [(0.0, 2.0), (2.3, 1e9)], "sample_period": 0.01}, linearize=False
    ),
    "formation_blocks.blocks.reference.reference_controller": Spec(linearize=False),
    "formation_blocks.blocks.trajectory.reference_trajectory": Spec(),
    "formation_blocks.blocks.governors.one_step.governor_controller": Spec(
        lambda: {"kind": "anti_windup+regularized"}, linearize=False
    ),
    "formation_blocks.blocks.governors.mpc.mpc_governor": Spec(linearize=False),
    # the example systems the documentation draws (a QP inside: no FD comparison)
    "formation_blocks.blocks.reference.reference_controller_structure": Spec(linearize=False),
    # its NumPy blocks are traced into CasADi: exact AD through the QP's active set, which
    # ct.linearize's finite differences only approximate there
    "formation_blocks.blocks.reference.reference_controller_internals": Spec(linearize=False),
    "formation_blocks.analysis.diagrams.plain_feedback_example": Spec(),
}

# the thesis's blocks: these must always be found
REQUIRED = {
    "formation_blocks.blocks.vehicle.quadrotor",
    "formation_blocks.blocks.control.altitude_yaw_controller",
    "formation_blocks.blocks.control.attitude_controller",
    "formation_blocks.blocks.control.position_controller",
    "formation_blocks.blocks.control.closed_loop_vehicle",
}

SKIP_MODULES = {"cli"}
SKIP_PACKAGES = {"core", "engine"}  # the block framework and the engine, not blocks
EXTRA_MODULES = ("analysis.diagrams",)  # the example loop the documentation draws
GENERIC_LABEL = re.compile(r"^[uyx]\[\d+\]$")


def discover_factories() -> dict[str, Callable]:
    """Public functions of formation_blocks modules that return an I/O system."""
    found = {}
    names = [
        i.name.removeprefix(f"{fb.__name__}.")
        for i in pkgutil.walk_packages(fb.__path__, f"{fb.__name__}.")
    ]
    names = [n for n in names if n.split(".")[0] != "analysis"] + list(EXTRA_MODULES)
    for module_name in names:
        parts = module_name.split(".")
        if (
            any(p.startswith("_") for p in parts)
            or parts[-1] in SKIP_MODULES
            or parts[0] in SKIP_PACKAGES
        ):
            continue
        module = importlib.import_module(f"{fb.__name__}.{module_name}")
        for name, obj in vars(module).items():
            if name.startswith("_") or not inspect.isfunction(obj):
                continue
            if obj.__module__ != module.__name__:
                continue
            try:
                ret = inspect.signature(obj, eval_str=True).return_annotation
            except (NameError, TypeError):
                continue
            if (
                isinstance(ret, type)
                and issubclass(ret, ct.InputOutputSystem)
                and not issubclass(ret, ct.StateSpace)
            ):
                found[f"{module.__name__}.{name}"] = obj
    return found


DISCOVERED = discover_factories()


def _needs_arguments(factory) -> list[str]:
    return [
        p.name
        for p in inspect.signature(factory).parameters.values()
        if p.default is inspect.Parameter.empty
        and p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)
        and p.name != "name"
    ]


def test_required_factories_are_discovered():
    assert REQUIRED <= set(DISCOVERED), REQUIRED - set(DISCOVERED)


def test_every_factory_can_be_built():
    missing = [
        f"{qual} (needs {', '.join(_needs_arguments(f))})"
        for qual, f in DISCOVERED.items()
        if qual not in FACTORIES and _needs_arguments(f)
    ]
    assert not missing, "add an entry to FACTORIES in tests/test_contract.py for: " + "; ".join(
        missing
    )


def _build(qual: str, name: str):
    spec = FACTORIES.get(qual, Spec())
    return DISCOVERED[qual](**spec.kwargs(), name=name), spec


def _random_point(sys, rng):
    t = float(rng.uniform(0.0, 5.0))
    x = 0.3 * rng.standard_normal(sys.nstates)
    u = 0.3 * rng.standard_normal(sys.ninputs)
    return t, x, u


def _is_discrete(sys) -> bool:
    return sys.isdtime(strict=True)


FACTORY_IDS = sorted(DISCOVERED)


@pytest.mark.parametrize("qual", FACTORY_IDS)
def test_accepts_name_and_has_named_signals(qual):
    sys, _ = _build(qual, name="contract_block")
    assert sys.name == "contract_block"
    assert sys.noutputs > 0
    for kind, labels in (
        ("input", sys.input_labels),
        ("output", sys.output_labels),
        ("state", sys.state_labels),
    ):
        generic = [s for s in labels if GENERIC_LABEL.match(s)]
        assert not generic, f"{qual}: generic {kind} names {generic}"
        assert len(set(labels)) == len(labels), f"{qual}: duplicate {kind} names"


@pytest.mark.parametrize("qual", FACTORY_IDS)
def test_symbolic_block_matches_callbacks(qual):
    sys, _ = _build(qual, name="contract_block")
    block = symbolic_block(sys)
    assert (block.nstates, block.ninputs, block.noutputs) == (
        sys.nstates,
        sys.ninputs,
        sys.noutputs,
    )
    rng = np.random.default_rng(20160)
    for _ in range(3):
        t, x, u = _random_point(sys, rng)
        np.testing.assert_allclose(
            np.asarray(block.output(t, x, u), dtype=float).ravel(),
            sys.output(t, x, u),
            rtol=1e-9,
            atol=1e-9,
            err_msg=f"{qual}: output",
        )
        if not sys.nstates:
            continue
        if _is_discrete(sys):
            symbolic = block.step(t, x, u)
        else:
            symbolic = block.update(t, x, u)
        np.testing.assert_allclose(
            np.asarray(symbolic, dtype=float).ravel(),
            sys.dynamics(t, x, u),
            rtol=1e-9,
            atol=1e-9,
            err_msg=f"{qual}: state update",
        )


@pytest.mark.parametrize("qual", FACTORY_IDS)
def test_ad_linearization_equals_finite_differences(qual):
    sys, spec = _build(qual, name="contract_block")
    if not spec.linearize or _is_discrete(sys):
        pytest.skip("sampled block or QP inside: no smooth linearization to compare")
    rng = np.random.default_rng(42)
    t, x, u = _random_point(sys, rng)
    exact = linearize(sys, x, u, t=t)
    numeric = ct.linearize(sys, x, u, t=t, copy_names=True)
    assert exact.name == numeric.name
    assert exact.input_labels == numeric.input_labels
    assert exact.output_labels == numeric.output_labels
    if sys.nstates:
        assert exact.state_labels == numeric.state_labels
    for m in "ABCD":
        np.testing.assert_allclose(
            getattr(exact, m), getattr(numeric, m), rtol=1e-5, atol=1e-5, err_msg=f"{qual}: {m}"
        )
