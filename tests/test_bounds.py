"""Allocations are bounded before they happen: a refusal in one line, never bad_alloc.

The cases run in one subprocess under ``ulimit -v`` (3 GiB of address space), as a
user's command would: each clean refusal must come before any large allocation.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

CASES = {
    "steps between two outputs": ({"duration": 1e7, "output_step": 1e6}, "smaller output step"),
    "steps in the run": ({"duration": 1e8, "output_step": 1e4, "dt": 0.01}, "integration steps"),
    "huge but finite": ({"duration": 1e300, "output_step": 1e299}, "integration steps"),
}


NETWORK_CASES = {
    "links.sample_period": {"links": {"mode": "networked", "sample_period": 1e-7}},
    "links.delay": {"links": {"mode": "networked", "delay": 10**9}},
    "links.per_link[1].delay": {
        "links": {"mode": "networked", "per_link": [{"link": [1, 2], "delay": 100000}]}
    },
    "faults[1].mttf": {
        "links": {"mode": "networked"},
        "faults": [{"kind": "random_links", "mttf": 1e-9, "mttr": 1e-9}],
    },
}
"""Small inputs that once asked for unbounded work: 1.2e8 link rounds, a buffer of 1e9
rounds, a failure schedule of 6e9 outages per link."""


def limited(folder, run) -> subprocess.CompletedProcess:
    """Every case of this module run in one subprocess under the limit, as a user's command
    (a background job, tests/background_jobs.py).

    A run case prints ``case | REFUSED message`` (or ``| RAN``); a network case
    ``REFUSED key | message``.
    """
    code = (
        "import resource, sys\n"
        "resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))\n"
        "from formation_blocks.scenario import Scenario, ScenarioError\n"
        f"for case, (run, _) in {CASES!r}.items():\n"
        "    s = Scenario.from_dict({'run': run})\n"
        "    try:\n"
        "        s.run()\n"
        "    except ValueError as err:\n"
        "        print(case, '| REFUSED', str(err).replace(chr(10), ' '))\n"
        "    else:\n"
        "        print(case, '| RAN')\n"
        f"for key, data in {NETWORK_CASES!r}.items():\n"
        "    try:\n"
        "        Scenario.from_dict(data).run()\n"
        "    except ScenarioError as err:\n"
        "        print('REFUSED', key, '|', err)\n"
    )
    out = run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return out


@pytest.mark.background(job=limited)
@pytest.mark.parametrize("case", sorted(CASES))
def test_a_huge_run_is_refused_under_a_memory_limit(case, background):
    limited = background
    _, says = CASES[case]
    line = next(ln for ln in limited.stdout.splitlines() if ln.startswith(f"{case} | "))
    assert line.startswith(f"{case} | REFUSED") and says in line, line
    assert "bad_alloc" not in limited.stderr and "MemoryError" not in limited.stderr


@pytest.mark.background(job=limited)
def test_network_and_failure_bounds_refuse_before_building_under_a_memory_limit(background):
    out = background
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("REFUSED")]
    assert [ln.split()[1] for ln in lines] == list(NETWORK_CASES), out.stdout
    for line in lines:
        key, message = line.split(" ", 1)[1].split(" | ")
        assert message.startswith(f"{key}: ") and "more than" in message, line


def test_network_bounds_follow_the_run_length_and_the_api():
    """The link rounds are counted from the duration, and fb.run_formation checks too."""
    import formation_blocks as fb
    from formation_blocks.run import MAX_LINK_ROUNDS, NetworkBoundError, check_network_size
    from formation_blocks.scenario import Scenario, ScenarioError

    period = 1.0 / MAX_LINK_ROUNDS  # exactly the bound over 1 s
    check_network_size(1.0, fb.NetworkModel(sample_period=period))
    with pytest.raises(NetworkBoundError, match="link rounds"):
        check_network_size(2.0, fb.NetworkModel(sample_period=period))
    links = {"mode": "networked", "sample_period": 1e-6}
    Scenario.from_dict({"run": {"duration": 1.0}, "links": links})  # 1e6 rounds: accepted
    with pytest.raises(ScenarioError, match=r"^links\.sample_period: 1\.2e\+07 link rounds"):
        Scenario.from_dict({"run": {"duration": 12.0}, "links": links})
    with pytest.raises(NetworkBoundError, match="delay = 1001"):
        fb.run_formation(duration=1.0, links="networked", network=fb.NetworkModel(delay=1001))
    faults = [fb.RandomLinkFailures(mttf=0.005, mttr=0.005, horizon=12.0)]
    with pytest.raises(NetworkBoundError, match="1.2e\\+03 times"):
        fb.run_formation(duration=12.0, links="networked", faults=faults)


def test_the_refusals_survive_pickling():
    """A Dask worker's exception reaches the client pickled: each refusal must come back
    with its message and attributes, not as a TypeError about missing arguments."""
    import pickle

    from formation_blocks.bounds import DurationError, NetworkBoundError, SwarmSizeError
    from formation_blocks.scenario import ScenarioError

    errors = [
        DurationError("duration", -1.0, "-1.0: must be a positive time in s"),
        SwarmSizeError(100000),
        NetworkBoundError("per_link[(1, 2)].delay", 5000, "too long", (1, 2)),
        ScenarioError("links.delay", "too long", source="a.toml"),
    ]
    for err in errors:
        back = pickle.loads(pickle.dumps(err))
        assert type(back) is type(err) and str(back) == str(err)
        assert vars(back) == vars(err)


def _grid(values: int, keys: int) -> dict:
    names = [f"gains.k{c}{a}" for c in "12" for a in "xyz"]
    names += [f"vehicle.{k}" for k in ("m", "k_aer_x", "k_aer_y", "k_aer_z", "ft_max", "g")]
    return {name: [1.0 + i / 100 for i in range(values)] for name in names[:keys]}


SIZE_CASES = {
    # key: (what is called, the fragment the one-line refusal must hold)
    "formation.n": ("Scenario.from_dict({'formation': {'n': 100000}, "
                    "'graph': {'kind': 'erdos_renyi'}}).run()", "at most 5000 vehicles"),
    "wind.components": ("Scenario.from_dict({'wind': {'gust_rms': 1.0, "
                        "'components': 10**9}}).run()", "at most 1000"),
    "GovernorSettings.horizon": ("fb.run_formation(duration=1.0, correction='mpc', "
                                 "governor=fb.GovernorSettings(horizon=10**6))", "at most 200"),
    "grid": (f"fb.sweep({{'grid': {_grid(10, 12)!r}}}, OUT)", "1e+12 runs"),
    "random.samples": ("fb.sweep({'random': {'samples': 10**12, "
                       "'gains.k1x': {'uniform': [0.2, 0.3]}}}, OUT)", "1e+12 runs"),
    "replicates": ("fb.sweep({'replicates': 10**12}, OUT)", "1e+12 runs"),
    "trace_step": ("fb.sweep({'trace_step': 1e-9, 'grid': {'gains.k1x': [0.2, 0.3]}}, OUT)",
                   "trace instants"),
    "chunk_size": ("fb.sweep({'chunk_size': 10**12, 'random': {'samples': 100, "
                   "'gains.k1x': {'uniform': [0.2, 0.3]}}}, OUT)", "held whole"),
}  # fmt: skip
"""The other keys that size an allocation: the swarm, the gusts' sines, an MPC plan's
horizon, and a sweep's runs, traces and chunks (the duration, steps, link rounds, delays
and failure schedules are the cases above)."""


def size_refusals(folder, run) -> tuple[subprocess.CompletedProcess, list[str]]:
    """One process under ``ulimit -v`` (3 GiB) runs every case in turn: each must be
    refused with a ValueError naming its key, before anything is allocated or written (a
    background job, tests/background_jobs.py). Returns the process and what the sweeps'
    output folder holds afterwards."""
    tmp_path = folder / "sweeps"
    tmp_path.mkdir()
    cases = {key: call for key, (call, _) in SIZE_CASES.items()}
    code = (
        "import resource, sys\n"
        "resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, 3 * 2**30))\n"
        "import formation_blocks as fb\n"
        "from formation_blocks.scenario import Scenario\n"
        f"for key, call in {cases!r}.items():\n"
        f"    OUT = {str(tmp_path)!r} + '/' + key\n"
        "    try:\n"
        "        eval(call)\n"
        "        print('ACCEPTED', key)\n"
        "    except ValueError as err:\n"
        "        print('REFUSED', key, '|', str(err).replace(chr(10), ' '))\n"
        "    except BaseException as err:\n"
        "        print('CRASHED', key, '|', type(err).__name__, str(err)[:300])\n"
    )
    out = run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    return out, sorted(p.name for p in tmp_path.iterdir())


@pytest.mark.background(job=size_refusals)
def test_every_size_key_is_refused_in_one_line_under_a_memory_limit(background):
    out, written = background
    assert out.returncode == 0, out.stderr[-2000:]
    lines = {ln.split()[1]: ln for ln in out.stdout.splitlines() if ln.split()[:1] != []}
    for key, (_, says) in SIZE_CASES.items():
        line = lines.get(key, f"NOTHING {key}")
        assert line.startswith("REFUSED"), line
        message = line.split(" | ", 1)[1]
        assert key.rpartition(".")[2] in message and says in message, line
    assert "bad_alloc" not in out.stderr and "MemoryError" not in out.stderr
    assert written == []  # no sweep made its output folder
