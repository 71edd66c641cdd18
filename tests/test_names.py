"""One name for one thing (``docs/development/names.md``): ``params`` is python-control's
dict, the dataclasses are ``vehicle=``, ``gains=``, ``controller=``, the reference
controller is ``correction=``.

The old spellings still work for one release: an old-spelling call gives the
answer of the new one to the bit and one DeprecationWarning naming the new
keyword; both spellings at once are a TypeError. The project itself uses none of
them: not in its code, notebooks or docs, and not at run time.
"""

from __future__ import annotations

import ast
import json
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.analysis import hover, hover_loops  # every rename recorded
from formation_blocks.blocks.ground_robot import ground_robot_limit_violation
from formation_blocks.core.renames import RENAMED, renamed_keywords
from formation_blocks.scenario import Scenario, list_scenarios, load_scenario

ROOT = Path(__file__).resolve().parents[1]
OWN = r".*keyword \w+= is now \w+="
"""The start of every renamed-keyword warning (``formation_blocks.core.renames.MESSAGE``)."""

QUAD = fb.QuadrotorParams(m=0.5, theta_max=0.3)
GAINS = fb.VehicleGains(k1x=0.8)
CONTROLLER = fb.ReferenceControllerParams(kp=80.0, h3=2.0)
ROBOT = fb.GroundRobotParams(v_max=1.2)
X12 = np.linspace(0.1, 1.2, 12)


def _once(call, old: str, new: str):
    """``call()``, checking that it warns exactly once, naming ``new=``."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = call()
    messages = [str(w.message) for w in caught if w.category is DeprecationWarning]
    assert len(messages) == 1 and f"{old}= is now {new}=" in messages[0], messages
    assert caught[0].filename == __file__, "attributed to the caller's line"
    return out


def _system(sys):
    """What identifies a built block: its params and its dynamics at a point."""
    x = X12[: sys.nstates] if sys.nstates else []
    u = np.linspace(0.2, 0.9, sys.ninputs)
    rhs = sys.dynamics(0.0, x, u) if sys.nstates else []
    return dict(sys.params), np.asarray(rhs), np.asarray(sys.output(0.0, x, u))


V = np.array([[1.0, 0.2], [0.5, -0.3], [0.0, 0.1]])
A = np.array([[0.1, 0.4], [0.2, 0.0], [0.0, 0.0]])
SOLVE = ([0] * 6, [0] * 6, [0, 0, 5, 0, 0, 0], [1, 1, 0], [-1, -1, 0])

OURS = {q: r for q, r in RENAMED.items() if q.startswith("formation_blocks.")}
"""The library's renames (a test's own toy decorations are recorded too)."""

CASES = {
    "quadrotor": (lambda: _system(fb.quadrotor(params=QUAD)), lambda: _system(fb.quadrotor(vehicle=QUAD)), "params", "vehicle"),
    "closed_loop_vehicle": (lambda: _system(fb.closed_loop_vehicle(params=QUAD, gains=GAINS)),
                            lambda: _system(fb.closed_loop_vehicle(vehicle=QUAD, gains=GAINS)), "params", "vehicle"),
    "position_controller": (lambda: _system(fb.position_controller(params=QUAD)),
                            lambda: _system(fb.position_controller(vehicle=QUAD)), "params", "vehicle"),
    "altitude_yaw_controller": (lambda: _system(fb.altitude_yaw_controller(params=QUAD)),
                                lambda: _system(fb.altitude_yaw_controller(vehicle=QUAD)), "params", "vehicle"),
    "acceleration_limits": (lambda: fb.acceleration_limits(params=QUAD, velocity=V),
                            lambda: fb.acceleration_limits(vehicle=QUAD, velocity=V), "params", "vehicle"),
    "terminal_velocities": (lambda: fb.terminal_velocities(params=QUAD),
                            lambda: fb.terminal_velocities(vehicle=QUAD), "params", "vehicle"),
    "ground_robot_vehicle": (lambda: _system(fb.ground_robot_vehicle(params=ROBOT)),
                             lambda: _system(fb.ground_robot_vehicle(vehicle=ROBOT)), "params", "vehicle"),
    "ground_robot_limit_violation": (lambda: ground_robot_limit_violation(params=ROBOT, velocity=V, acceleration=A),
                                     lambda: ground_robot_limit_violation(vehicle=ROBOT, velocity=V, acceleration=A),
                                     "params", "vehicle"),
    "reference_controller": (lambda: _system(fb.reference_controller(params=CONTROLLER)),
                             lambda: _system(fb.reference_controller(controller=CONTROLLER)), "params", "controller"),
    "solve_correction": (lambda: fb.solve_correction(*SOLVE, quad_params=QUAD).c_a,
                         lambda: fb.solve_correction(*SOLVE, vehicle=QUAD).c_a, "quad_params", "vehicle"),
    "hover accel_limits": (lambda: hover_loops.accel_limits(params=QUAD, velocity=V[:, 0]),
                           lambda: hover_loops.accel_limits(vehicle=QUAD, velocity=V[:, 0]), "params", "vehicle"),
    "formation_diagram": (lambda: fb.formation_diagram(quad_params=QUAD).params,
                          lambda: fb.formation_diagram(vehicle=QUAD).params, "quad_params", "vehicle"),
}  # fmt: skip
"""Old-spelling call, new-spelling call, old keyword, new keyword."""


def _same(a, b):
    """Equal to the bit, through dicts, tuples and arrays."""
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, tuple | list):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _same(x, y)
    else:
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b), strict=True)


@pytest.mark.parametrize("name", sorted(CASES))
def test_an_old_spelling_gives_the_answer_of_the_new_one_bitwise(name):
    old_call, new_call, old, new = CASES[name]
    with warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)
        expected = new_call()  # the new spelling warns nothing
    _same(_once(old_call, old, new), expected)


def test_the_answer_follows_the_old_keywords_value():
    """The old keyword is not dropped: another value gives another block."""
    light = _once(lambda: _system(fb.quadrotor(params=QUAD)), "params", "vehicle")
    heavy = _once(
        lambda: _system(fb.quadrotor(params=fb.QuadrotorParams(m=0.3))), "params", "vehicle"
    )
    assert light[0]["m"] == 0.5 and heavy[0]["m"] == 0.3
    assert not np.array_equal(light[1], heavy[1])


@pytest.fixture(scope="module")
def anti_windup():
    return fb.run_formation(correction="anti_windup", vehicle=QUAD, duration=0.5, warn=False)


def test_the_old_reference_keyword_runs_the_same_governor(anti_windup):
    old = _once(
        lambda: fb.run_formation(reference="anti_windup", vehicle=QUAD, duration=0.5, warn=False),
        "reference",
        "correction",
    )
    assert old.diagram.info["correction"] == "anti_windup"
    np.testing.assert_array_equal(old.response.outputs, anti_windup.response.outputs, strict=True)
    violation = {"new": fb.vehicle_limit_violation(anti_windup.response, vehicle=QUAD)}
    violation["old"] = _once(
        lambda: fb.vehicle_limit_violation(anti_windup.response, quad_params=QUAD),
        "quad_params",
        "vehicle",
    )
    _same(violation["old"], violation["new"])


def test_reference_with_the_old_bool_keeps_its_meaning():
    off = fb.formation_diagram(correction=False)
    old_off = _once(
        lambda: fb.formation_diagram(correction=False, reference="mpc"), "reference", "correction"
    )
    assert old_off.info["correction"] is False and [b.name for b in old_off.blocks] == [
        b.name for b in off.blocks
    ]
    old_on = _once(
        lambda: fb.formation_diagram(correction=True, reference="mpc"), "reference", "correction"
    )
    assert (
        old_on.info["correction"] == "mpc"
        and fb.formation_diagram().info["correction"] == "thesis"
    )


def test_old_and_new_together_are_refused():
    for qual, renames in OURS.items():
        if qual.rsplit(".", 1)[1].startswith("_"):
            continue
        module, _, name = qual.rpartition(".")
        fn = getattr(__import__(module, fromlist=[name]), name)
        for old, new in renames.items():
            if old == "reference":
                continue
            with pytest.raises(
                TypeError, match=rf"got both {new}= and its old name {old}=: give {new}= only"
            ):
                fn(**{old: None, new: None})
    with pytest.raises(TypeError, match=r"correction='thesis' and its old name reference='mpc'"):
        fb.formation_diagram(correction="thesis", reference="mpc")
    with pytest.raises(TypeError, match="got both vehicle= and its old name params="):
        fb.quadrotor(QUAD, params=QUAD)  # the new one given by position


def test_an_unknown_correction_names_the_choices():
    with pytest.raises(
        ValueError, match=r"correction = 'pid' is not a known.*'thesis'.*False for none"
    ):
        fb.formation_diagram(correction="pid")


def test_the_decorator_refuses_a_rename_that_cannot_be():
    with pytest.raises(TypeError, match="cannot rename params= to vehicle="):

        @renamed_keywords(params="vehicle")
        def f(gains=None):
            return gains

    with pytest.raises(TypeError, match="with \\*args cannot be wrapped"):

        @renamed_keywords(params="vehicle")
        def g(*args, vehicle=None):
            return vehicle


# ------------------------------------------------------------------ the project's own code


def _old_keywords() -> dict[str, dict[str, str]]:
    old: dict[str, dict[str, str]] = {}
    for qual, renames in OURS.items():
        old.setdefault(qual.rsplit(".", 1)[1], {}).update(renames)
    for passes_on in ("run_formation", "formation_system"):  # formation_diagram's arguments
        old[passes_on] = old["formation_diagram"]
    return old


def _sources():
    """(where, Python source) of every code file, notebook cell and docs code block."""
    files = [*ROOT.glob("*.md")]
    for folder in ("formation_blocks", "analysis", "tests", "docs", "examples", "binder"):
        files += [p for p in (ROOT / folder).rglob("*") if p.suffix in (".py", ".ipynb", ".md")]
    for path in (p for p in files if "_build" not in p.parts):
        text = path.read_text(encoding="utf-8")
        where = path.relative_to(ROOT)
        if path.suffix == ".py":
            yield where, text
        elif path.suffix == ".ipynb":
            for k, cell in enumerate(json.loads(text)["cells"]):
                if cell["cell_type"] == "code":
                    lines = "".join(cell["source"]).splitlines()
                    yield (
                        f"{where} cell {k}",
                        "\n".join(l for l in lines if not l.lstrip().startswith(("%", "!"))),
                    )
        else:
            for k, block in enumerate(re.findall(r"```[^\n]*\n(.*?)```", text, re.S)):
                yield f"{where} block {k}", re.sub(r"(?m)^(>>>|\.\.\.) ?", "", block)


def _old_spellings(source: str, old: dict) -> list[str]:
    if not any(f"{k}=" in source for renames in old.values() for k in renames):
        return []  # none of the old keywords: no need to parse
    try:
        tree = ast.parse(source)
    except SyntaxError:
        return []  # a shell or TOML block
    local = {  # a name bound here (``run = simulate``) is not the renamed function
        target.id
        for node in ast.walk(tree)
        if isinstance(node, ast.Assign)
        for target in node.targets
        if isinstance(target, ast.Name)
    }
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            if isinstance(func, ast.Name) and name in local:
                continue
            found += [
                f"line {node.lineno}: {name}({k.arg}=)"
                for k in node.keywords
                if k.arg in old.get(name, {})
            ]
    return found


def test_no_old_spelling_in_the_projects_code_notebooks_and_docs():
    old = _old_keywords()
    found = [f"{where} {hit}" for where, src in _sources() for hit in _old_spellings(src, old)]
    allowed = {"tests/test_names.py", "tests/test_kwargs.py"}  # the old spellings on purpose
    found = [f for f in found if f.split(" ")[0] not in allowed]
    assert not found, f"use the new keyword names (docs/development/names.md): {found}"


def test_the_source_check_can_fail():
    old = _old_keywords()
    assert _old_spellings("fb.run_formation(reference='mpc', duration=1)", old) == [
        "line 1: run_formation(reference=)"
    ]
    assert _old_spellings("fb.quadrotor(vehicle=q, params=None)", old) == [
        "line 1: quadrotor(params=)"
    ]
    assert not _old_spellings("fb.simulate(sys, t, params={'m': 1})", old)
    # the hover study's run(params=) is renamed; a name bound in the source is not it
    assert f"{hover.run.__module__}.run" in OURS
    assert _old_spellings("hover.run(out, params=q)", old) == ["line 1: run(params=)"]
    assert not _old_spellings("run = fb.simulate\nrun(sys, t, params={'m': 1})", old)


def test_the_projects_entry_points_raise_no_renamed_keyword_warning():
    """Every shipped scenario builds, the thesis runs, the studies' fleets and the
    chapter-5 options resolve, with the project's own deprecations as errors."""
    from formation_blocks.analysis import chapter5, study_heterogeneous

    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=OWN, category=DeprecationWarning)
        for name in list_scenarios():
            fb.formation_diagram(**load_scenario(name).formation_kwargs())
        Scenario.from_dict({"run": {"duration": 0.6}, "correction": {"kind": "anti_windup"}}).run(
            warn=False
        )
        load_scenario("thesis").with_run(duration=0.6).run(warn=False)
        for controller in ("none", "thesis_own", "mpc"):
            fb.formation_diagram(**study_heterogeneous._controller(controller))
        chapter5._check_overrides({"vehicle": QUAD, "gains": GAINS})
