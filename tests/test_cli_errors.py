"""The command line: one line per error, a status per kind, no traceback; signals.

These run the real ``formation-blocks`` command in a subprocess, and the signal tests send
real SIGINT/SIGTERM to a real ``formation-blocks thesis`` run. A command that needs nothing
from the test but its files runs as a background job (``tests/background_jobs.py``): on the
machine's other core while the suite goes on.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from formation_blocks.analysis import cli
from formation_blocks.scenario.model import SCENARIO_DIR

EXE = [sys.executable, "-m", "formation_blocks"]


def run_cli(*args: str, cwd=None, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*EXE, *args], capture_output=True, text=True, timeout=timeout, cwd=cwd,
        env={**os.environ, "MPLBACKEND": "Agg"},
    )  # fmt: skip


def one_line(done: subprocess.CompletedProcess) -> str:
    lines = done.stderr.strip().splitlines()
    assert "Traceback" not in done.stderr, done.stderr
    assert len(lines) == 1, done.stderr
    return lines[0]


def scenario_text(**changes: str) -> str:
    text = (SCENARIO_DIR / "thesis.toml").read_text()
    for old, new in changes.items():
        text = text.replace(old, new)
    return text


def scenario(tmp_path: Path, **changes: str) -> Path:
    path = tmp_path / "case.toml"
    path.write_text(scenario_text(**changes))
    return path


ENVIRON = dict(os.environ)
"""The environment at collection, before any test monkeypatches it (jobs run beside tests)."""


def process_job(*argv: str, files=None, env=None, timeout: float = 300):
    """A background job: ``argv`` run in its fresh folder, after writing ``files`` there.

    ``{folder}`` in an argument or an ``env`` value stands for that folder. The job returns the completed
    process and the folder.
    """

    def job(folder: Path, run):
        for name, text in (files or {}).items():
            (folder / name).write_text(text)
        args = [a.replace("{folder}", str(folder)) for a in argv]
        extra = {k: v.replace("{folder}", str(folder)) for k, v in (env or {}).items()}
        done = run(args, capture_output=True, text=True, timeout=timeout, cwd=folder,
                   env={**ENVIRON, "MPLBACKEND": "Agg", **extra})  # fmt: skip
        return done, folder

    return job


def cli_job(*args: str, files=None, timeout: float = 300):
    """A background job: ``formation-blocks ARGS`` (see :func:`process_job`)."""
    return process_job(*EXE, *args, files=files, timeout=timeout)


@pytest.mark.background(job=cli_job("thesis", "--out", ""))
def test_empty_out_is_an_error(background):
    done, folder = background
    assert done.returncode == cli.EXIT_USAGE
    assert "output folder is empty" in one_line(done)
    assert list(folder.iterdir()) == []


def test_empty_out_is_an_error_for_a_sweep(tmp_path):
    from formation_blocks.analysis import InputError
    from formation_blocks.analysis.sweep import run_sweep

    with pytest.raises(InputError, match="output folder is empty"):
        run_sweep(None, "")


@pytest.mark.background(job=cli_job("bench", "--dt", "-1", "--out", "{folder}/b"))
def test_bench_rejects_a_bad_step(background):
    done, folder = background
    assert done.returncode == cli.EXIT_USAGE
    assert "--dt -1.0" in one_line(done)
    assert not (folder / "b").exists()


@pytest.mark.background(job=cli_job("bench", "--sizes", "100000", "--out", "{folder}/b"))
def test_bench_rejects_a_huge_size_at_once(background):
    done, folder = background
    assert done.returncode == cli.EXIT_USAGE
    assert "n = 100000 is more than the 5000 vehicles" in one_line(done)
    assert not (folder / "b").exists()


def test_bench_rejects_an_unwritable_output_before_measuring(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("")
    from formation_blocks.analysis import bench

    measured = []
    original = bench.thesis_benchmark
    bench.thesis_benchmark = lambda *a: measured.append(a) or original(*a)
    try:
        with pytest.raises(cli_input_error()):
            bench.run(blocker / "out", sizes=(10,))
    finally:
        bench.thesis_benchmark = original
    assert measured == []  # rejected before the first measurement (was: after 111 s)


def cli_input_error():
    from formation_blocks.analysis import InputError

    return InputError


DIVERGING = scenario_text(
    **{"kappa = 100.0": "kappa = 1.0e6", "duration = 12.0": "duration = 1.0"}
)


@pytest.mark.background(
    job=cli_job("simulate", "{folder}/case.toml", "--out", "{folder}/out",
                files={"case.toml": DIVERGING})
)  # fmt: skip
def test_diverged_simulation_is_one_line_with_time_and_state(background):
    done, tmp_path = background
    out = tmp_path / "out"
    assert done.returncode == cli.EXIT_SIMULATION != cli.EXIT_USAGE
    line = one_line(done)
    # kappa = 1e6 is refused before the first step (the step is past RK4's stability
    # limit for the start linearization), with the time, the state and a step that works
    assert "past the stability limit" in line and "t = 0 s" in line and "mostly" in line
    assert not out.exists() and [p for p in tmp_path.iterdir() if "partial" in p.name] == []


MATHTEXT_NAME = r"bad $\undefinedmacro{$ name"


@pytest.mark.background(
    job=cli_job("simulate", "{folder}/case.toml", "--out", "{folder}/out", "--quiet",
                files={"case.toml": scenario_text(**{'name = "thesis"': f"name = '{MATHTEXT_NAME}'",
                                                     "duration = 12.0": "duration = 1.0"})})
)  # fmt: skip
def test_user_text_is_not_mathtext(background):
    name = MATHTEXT_NAME
    done, folder = background
    out = folder / "out"
    assert done.returncode == 0, done.stderr
    assert (out / "positions.png").stat().st_size > 10_000
    from matplotlib.figure import Figure

    from formation_blocks.analysis.figures import plain_text

    fig = Figure()
    title = fig.suptitle(plain_text(name))
    fig.canvas.draw()  # would raise ParseFatalException if parsed as mathtext
    assert not title._preprocess_math(title.get_text())[1]  # drawn as plain text


@pytest.mark.background(
    job=cli_job("simulate", "{folder}/deep.toml", "--out", "{folder}/o",
                files={"deep.toml": "x = " + "[" * 50_000 + "]" * 50_000 + "\n"})
)  # fmt: skip
def test_deeply_nested_toml_is_one_line(background):
    done, _ = background
    assert done.returncode == cli.EXIT_USAGE
    assert "nested too deeply" in one_line(done)


HUGE = '[formation]\nn = 100000\nshape = "grid"\n\n[graph]\nkind = "erdos_renyi"\n'


@pytest.mark.background(
    job=cli_job("simulate", "{folder}/huge.toml", "--out", "{folder}/o",
                files={"huge.toml": HUGE}, timeout=120)
)  # fmt: skip
def test_huge_swarm_is_refused_up_front(background):
    done, _ = background
    assert done.returncode == cli.EXIT_USAGE  # was: MemoryError after 67 s and 9.9 GB
    line = one_line(done)
    assert "n = 100000 vehicles" in line and "GiB" in line and "at most 5000" in line


def test_unexpected_error_is_one_line_and_debug_shows_the_traceback(tmp_path, monkeypatch, capsys):
    module = tmp_path / "fb_broken_study.py"
    module.write_text(
        "def add_arguments(parser):\n    pass\n\ndef main(args):\n    return {}['missing key']\n"
    )
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(
        cli, "SUBCOMMANDS", (*cli.SUBCOMMANDS, cli.Subcommand("broken", "fb_broken_study", "x"))
    )
    assert cli.main(["broken"]) == cli.EXIT_FAILED
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "KeyError" in err and "--debug" in err
    assert cli.main(["broken", "--debug"]) == cli.EXIT_FAILED
    err = capsys.readouterr().err
    assert "Traceback" in err and "fb_broken_study.py" in err


def children(pid: int) -> set[int]:
    found = set()
    for task in Path(f"/proc/{pid}/task").glob("*"):
        text = (task / "children").read_text() if (task / "children").exists() else ""
        found |= {int(c) for c in text.split()}
    return found


def alive(pid: int) -> bool:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def start_thesis(tmp_path: Path) -> tuple[subprocess.Popen, Path]:
    out = tmp_path / "results"
    out.mkdir()
    (out / "keep.txt").write_text("from an earlier run\n")
    scratch = tmp_path / "tmpdir"  # the run's TMPDIR: the hover worker's scratch goes here
    scratch.mkdir()
    proc = subprocess.Popen(
        # the full 12 s run (tens of seconds with its figures): the signal, 0.5 s after the
        # worker starts, lands mid-run however fast the engine gets (a 1 s run now ended first)
        [*EXE, "thesis", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
        env={**os.environ, "MPLBACKEND": "Agg", "TMPDIR": str(scratch)},
    )  # fmt: skip
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline:  # the run is under way: partial folder and worker
        partial = list(tmp_path.glob(".results.partial-*"))
        kids = [k for k in children(proc.pid) if "spawn_main" in Path(f"/proc/{k}/cmdline").read_text()] if alive(proc.pid) else []  # fmt: skip
        if partial and kids:
            return proc, out
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    proc.kill()
    pytest.fail("the thesis run did not start its hover worker in time")


@pytest.mark.slow
@pytest.mark.parametrize(
    ("sig", "group", "status", "word"),
    [
        (signal.SIGTERM, False, cli.EXIT_TERMINATED, "terminated"),
        (signal.SIGINT, True, cli.EXIT_INTERRUPTED, "interrupted"),  # Ctrl-C: whole group
    ],
)
def test_signal_during_thesis_leaves_nothing(tmp_path, sig, group, status, word):
    proc, out = start_thesis(tmp_path)
    worker = {k for k in children(proc.pid) if alive(k)}
    time.sleep(0.5)
    os.killpg(proc.pid, sig) if group else proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=120)  # waits for every holder of the pipes
    assert proc.returncode == status, stderr
    assert "Traceback" not in stderr and "BrokenPipeError" not in stderr, stderr
    assert stderr.strip().splitlines()[-1] == f"formation-blocks thesis: {word}"
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert [p.name for p in tmp_path.iterdir() if "partial" in p.name] == []
    assert list((tmp_path / "tmpdir").iterdir()) == []  # nor the worker's scratch folder
    time.sleep(0.5)
    assert not any(alive(k) for k in worker), "a worker outlived the run"


@pytest.mark.slow
def test_worker_dies_with_a_killed_parent(tmp_path):
    proc, out = start_thesis(tmp_path)
    worker = {k for k in children(proc.pid) if alive(k)}
    proc.kill()  # SIGKILL: no handler runs; the kernel ends the worker (PR_SET_PDEATHSIG)
    proc.communicate(timeout=120)
    deadline = time.monotonic() + 10
    while any(alive(k) for k in worker) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not any(alive(k) for k in worker)
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]  # only a hidden partial is left
    from formation_blocks.analysis import atomic_output_dir

    with atomic_output_dir(out) as tmp:  # the next run into it removes the dead run's partial
        (tmp / "x.txt").write_text("x")
    assert [p.name for p in tmp_path.iterdir() if "partial" in p.name] == []


@pytest.mark.slow
def test_sigint_during_import_prints_no_traceback(tmp_path):
    path = scenario(tmp_path, **{"duration = 12.0": "duration = 1.0"})
    for delay in (0.3, 1.0):
        proc = subprocess.Popen(
            [*EXE, "simulate", str(path), "--out", str(tmp_path / "o")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        )  # fmt: skip
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=120)
        assert proc.returncode == cli.EXIT_INTERRUPTED, stderr
        assert "Traceback" not in stderr and stderr.strip().endswith("interrupted"), stderr


SWALLOWING_STUDY = """
import os, signal, time
from formation_blocks.analysis import atomic_output_dir


def add_arguments(parser):
    parser.add_argument("--out")
    parser.add_argument("--wrap", action="store_true")


def main(args):
    with atomic_output_dir(args.out) as tmp:
        (tmp / "summary.json").write_text("{}")
        try:  # what a signal inside CasADi looks like to the run: its exception lost
            os.kill(os.getpid(), signal.{sig})
            time.sleep(1.0)
        except BaseException as err:
            if args.wrap:
                raise SystemError("<class 'list'> returned a result with an exception set") from err
        return 0
"""


SWALLOW_MAIN = (
    "import sys; from formation_blocks.analysis import cli; "
    "cli.SUBCOMMANDS = (*cli.SUBCOMMANDS, cli.Subcommand('swallow', 'fb_swallow_study', 'x')); "
    "sys.exit(cli.main(sys.argv[1:]))"
)


def swallow_job(sig: str, wrap: bool):
    """The swallowing study's command in a fresh process (a background job)."""
    return process_job(
        sys.executable, "-c", SWALLOW_MAIN, "swallow", "--out", "{folder}/o", *["--wrap"] * wrap,
        files={"fb_swallow_study.py": SWALLOWING_STUDY.replace("{sig}", sig)},
        env={"PYTHONPATH": "{folder}"}, timeout=60,
    )  # fmt: skip


@pytest.mark.parametrize(
    ("wrap", "sig", "status", "word"),
    [
        pytest.param(wrap, sig, status, word,
                     marks=pytest.mark.background(job=swallow_job(sig, wrap)))
        for wrap in (False, True)
        for sig, status, word in (("SIGTERM", 143, "terminated"), ("SIGINT", 130, "interrupted"))
    ],
)  # fmt: skip
def test_a_signal_whose_exception_the_run_lost_still_ends_it(background, sig, status, word, wrap):
    """CasADi checks signals itself: a SIGTERM landing inside it reached the run as a
    RuntimeError a fallback caught (the run went on and exited 0, outputs written) or as
    a SystemError ("error: SystemError", exit 1). The handlers record the signal: the run
    ends as terminated / interrupted and writes nothing."""
    done, tmp_path = background
    out = tmp_path / "o"
    assert done.returncode == status, done.stderr
    assert done.stderr.strip().splitlines()[-1] == f"formation-blocks swallow: {word}"
    assert not out.exists() and not list(tmp_path.glob(".o.partial-*"))
