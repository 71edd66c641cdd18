"""The standing hostile suite: every class of bad input the audits found, as data.

Each case is an input -- a scenario file, a sweep file, command-line flags or an
API call -- and the exit status and the one line it must give. The scenario keys'
cases are generated from the schema (``hostile_schema``): a key added to the schema
gets its bad values here without an edit. Every case is refused before any model
is built, so the command line runs in this process (``cli.main``), not in a child.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

import formation_blocks as fb
from formation_blocks.analysis import cli
from formation_blocks.sweeps.plan import _toml_value

from .hostile_schema import scenario_cases

pytestmark = pytest.mark.slow

USAGE = cli.EXIT_USAGE


@dataclass(frozen=True)
class Case:
    """One hostile input: ``argv`` after ``formation-blocks`` (``{file}`` is the written
    file, ``{out}`` an output folder that must not be created), the file's text or
    bytes, and the exit status and a pattern of the one line on stderr."""

    argv: tuple[str, ...]
    says: str
    file: str | bytes | None = None
    status: int = USAGE
    out_made: bool = False
    files: dict = field(default_factory=dict)


NETWORKED = '[links]\nmode = "networked"\n'
CASES = {
    # scenario files
    "scenario not UTF-8": Case(("simulate", "{file}", "--out", "{out}"), "not UTF-8", b"\xff\xfe[run]"),
    "scenario not TOML": Case(("simulate", "{file}", "--out", "{out}"), "not valid TOML", "[run\n"),
    "scenario nested deeply": Case(("simulate", "{file}", "--out", "{out}"), "nested too deeply",
                                   "x = " + "[" * 5000 + "]" * 5000 + "\n"),
    "scenario unknown table": Case(("simulate", "{file}", "--out", "{out}"), "unknown table", "[rn]\nx = 1\n"),
    "scenario missing": Case(("simulate", "no/such.toml", "--out", "{out}"), "no scenario file"),
    "scenario is a folder": Case(("simulate", ".", "--out", "{out}"), "is a folder"),
    "swarm too large": Case(("simulate", "{file}", "--out", "{out}"), r"formation\.n: n = 100000",
                            '[formation]\nn = 100000\n[graph]\nkind = "erdos_renyi"\n'),
    "link rounds": Case(("simulate", "{file}", "--out", "{out}"), r"links\.sample_period: 1\.2e\+08 link rounds",
                        NETWORKED + "sample_period = 1e-7\n"),
    "link delay": Case(("simulate", "{file}", "--out", "{out}"), r"links\.delay: an extra delay of 1,000,000,000",
                       NETWORKED + "delay = 1000000000\n"),
    "failure schedule": Case(("simulate", "{file}", "--out", "{out}"), r"faults\[1\]\.mttf: .* 6e\+09 times",
                             NETWORKED + '[[faults]]\nkind = "random_links"\nmttf = 1e-9\nmttr = 1e-9\n'),
    "fault on ideal links": Case(("simulate", "{file}", "--out", "{out}"), r"faults: need links\.mode",
                                 '[[faults]]\nkind = "link"\nedge = [1, 2]\nstart = 1.0\n'),
    "duration not whole steps": Case(("simulate", "{file}", "--out", "{out}"), r"run\.duration",
                                     "[run]\nduration = 1.005\n"),
    # sweep files
    "sweep not UTF-8": Case(("sweep", "{file}", "--out", "{out}"), "not UTF-8", b"\xff\xfe"),
    "sweep not TOML": Case(("sweep", "{file}", "--out", "{out}"), "not valid TOML", "[grid\n"),
    "sweep unknown key": Case(("sweep", "{file}", "--out", "{out}"), "basee: unknown sweep key", 'basee = "thesis"\n'),
    "sweep of 1e12 runs": Case(("sweep", "{file}", "--out", "{out}"), r"1e\+12 runs",
                               "[grid]\n" + "".join(f'"gains.k{c}{a}" = [{", ".join(str(0.1 + i / 100) for i in range(10))}]\n'
                                                    for c in "12" for a in "xyz") + "".join(
                                   f'"vehicle.{k}" = [{", ".join(str(1.0 + i / 100) for i in range(10))}]\n'
                                   for k in ("m", "Ixx", "Iyy", "Izz", "kd_x", "kd_y"))),
    "sweep trace_step 0": Case(("sweep", "{file}", "--out", "{out}"), "trace_step", "trace_step = 0\n"),
    "sweep bad distribution": Case(("sweep", "{file}", "--out", "{out}"), 'unknown distribution "normal"',
                                   '[random]\nsamples = 2\n"gains.k1x" = { normal = [0, 1] }\n'),
    "sweep loguniform at 0": Case(("sweep", "{file}", "--out", "{out}"), "low must be positive",
                                  '[random]\nsamples = 2\n"gains.k1x" = { loguniform = [0, 1] }\n'),
    "sweep key not dotted": Case(("sweep", "{file}", "--out", "{out}"), "not a dotted scenario key",
                                 "[grid]\nk1x = [1, 2]\n"),
    "sweep samples alone": Case(("sweep", "{file}", "--out", "{out}"), "given without any random axis",
                                "[random]\nsamples = 3\n"),
    "sweep bad value names the key": Case(("sweep", "{file}", "--out", "{out}"), r'grid\."run\.duration"',
                                          '[grid]\n"run.duration" = [-1.0, 2.0]\n'),
    "sweep inert axis": Case(("sweep", "{file}", "--out", "{out}"), "cannot change the result",
                             '[grid]\n"graph.seed" = [1, 2]\n[fixed]\n"graph.kind" = "erdos_renyi"\n"formation.n" = 6\n'),
    "sweep link rounds": Case(("sweep", "{file}", "--out", "{out}"), r"links\.sample_period: .* link rounds",
                              '[fixed]\n"links.mode" = "networked"\n[grid]\n"links.sample_period" = [0.01, 1e-8]\n'),
    "scheduler empty": Case(("sweep", "{file}", "--out", "{out}", "--scheduler", ""), "scheduler", '[grid]\n"gains.k1x" = [0.2, 0.3]\n'),
    "scheduler a word": Case(("sweep", "{file}", "--out", "{out}", "--scheduler", "word"), "scheduler", '[grid]\n"gains.k1x" = [0.2, 0.3]\n'),
    "scheduler bad port": Case(("sweep", "{file}", "--out", "{out}", "--scheduler", "tcp://127.0.0.1:99999"), "port",
                               '[grid]\n"gains.k1x" = [0.2, 0.3]\n'),
    "workers 0": Case(("sweep", "{file}", "--out", "{out}", "--workers", "0"), "workers", '[grid]\n"gains.k1x" = [0.2, 0.3]\n'),
    "repair nothing": Case(("sweep", "--repair", "{out}"), "no store"),
    # command-line flags
    "simulate without out": Case(("simulate", "thesis"), "give a scenario and an output folder"),
    "simulate empty out": Case(("simulate", "thesis", "--out", ""), "output folder is empty"),
    "unknown subcommand": Case(("simulat",), "invalid choice"),
}  # fmt: skip


def _line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert "Traceback" not in err, err
    assert len(lines) == 1 or (lines and lines[0].startswith("usage:")), err
    return lines[-1]


def _main(argv, tmp_path: Path, text=None) -> tuple[int, Path]:
    out = tmp_path / "out"
    path = tmp_path / "case.toml"
    if text is not None:
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
    args = [a.replace("{file}", str(path)).replace("{out}", str(out)) for a in argv]
    return cli.main(args), out


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_input(name, tmp_path, capsys, monkeypatch):
    case = CASES[name]
    monkeypatch.chdir(tmp_path)
    status, out = _main(case.argv, tmp_path, case.file)
    line = _line(capsys)
    assert status == case.status, line
    assert re.search(case.says, line), line
    assert out.exists() == case.out_made, f"{out} left behind"


SCHEMA_CASES = {c.name: c for c in scenario_cases()}


def test_the_schema_generates_cases_for_every_key():
    from formation_blocks.scenario import TABLES

    keys = {c.dotted for c in SCHEMA_CASES.values()}
    every = {f"{t}.{k}" for t, ks in TABLES.items() for k in ks}
    assert every == keys, sorted(every ^ keys)


@pytest.mark.parametrize("name", sorted(SCHEMA_CASES))
def test_bad_value_of_a_scenario_key(name, tmp_path, capsys):
    case = SCHEMA_CASES[name]
    text = f"[{case.table}]\n{case.key} = {_toml_value(case.value)}\n"
    status, out = _main(("simulate", "{file}", "--out", "{out}"), tmp_path, text)
    line = _line(capsys)
    assert status == USAGE, line
    assert re.search(rf": {re.escape(case.dotted)}(\[\d+\])?[.:]", line), line
    assert case.says in line, line
    assert not out.exists()


API = {
    "run_formation duration": (lambda: fb.run_formation(duration=-1.0), ValueError, "duration"),
    "run_formation n": (lambda: fb.run_formation(n=100000, graph=None), ValueError, "n = 100000"),
    "network delay": (lambda: fb.run_formation(duration=1.0, links="networked",
                                               network=fb.NetworkModel(delay=10**9)),
                      ValueError, "delay = 1000000000"),
    "network rounds": (lambda: fb.run_formation(duration=12.0, links="networked",
                                                network=fb.NetworkModel(sample_period=1e-7)),
                       ValueError, "link rounds"),
    "failure schedule": (lambda: fb.run_formation(duration=12.0, links="networked",
                                                  faults=[fb.RandomLinkFailures(1e-9, 1e-9)]),
                         ValueError, "mttf"),
    "network period": (lambda: fb.NetworkModel(sample_period=float("nan")), ValueError, "sample_period"),
    "simulate 2-D timepts": (lambda: fb.simulate(fb.quadrotor(), np.zeros((2, 3))), ValueError, "timepts"),
    "simulate text state": (lambda: fb.simulate(fb.quadrotor(), np.linspace(0, 0.1, 3),
                                                initial_state=["a"] * 12), TypeError, "initial_state"),
    "simulate nan growth": (lambda: fb.simulate(fb.quadrotor(), np.linspace(0, 0.1, 3),
                                                max_growth=float("nan")), ValueError, "max_growth"),
    "formation_system n": (lambda: fb.formation_system(n=-3), ValueError, "n"),
    "sweep workers": (lambda: fb.sweep({"grid": {"gains.k1x": [0.2, 0.3]}}, "unused", workers=0),
                      ValueError, "workers = 0"),
}  # fmt: skip


@pytest.mark.parametrize("name", sorted(API))
def test_hostile_api_call(name, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    call, error, says = API[name]
    with pytest.raises(error) as caught:
        call()
    message = str(caught.value)
    assert says in message and "\n" not in message.strip(), message
    assert list(tmp_path.iterdir()) == []
