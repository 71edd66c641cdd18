"""How a sweep starts: where its runs run, a finished resume, a signal during the start.

The signal tests use real processes, real signals and a real cluster:
``formation-blocks sweep --workers 2`` in a session of its own, signalled when its
cluster's fork server (importing the library) or its first worker process appears. It
must exit with the signal's status and its one line, print no traceback (a worker's
included), and leave no process and no store behind. The time from the signal to the
exit is printed, not asserted.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import psutil
import pytest

from formation_blocks.analysis import cli
from formation_blocks.sweeps import dask as local
from formation_blocks.sweeps.manifest import inspect

SWEEP = """
base = "thesis"
[fixed]
"run.duration" = 0.6
[grid]
"gains.k1x" = [0.2, 0.25, 0.3, 0.35]
"""


def _descendants(proc: psutil.Process) -> list[psutil.Process]:
    try:
        return proc.children(recursive=True)
    except psutil.Error:
        return []


def _gone(proc: psutil.Process) -> bool:
    try:
        return proc.status() == psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return True


def _signal_while_starting(tmp_path, signum, group: bool, when: str):
    """Start the sweep, wait for ``when`` ("forkserver": the fork server is up and
    importing; "worker": a worker process was forked), send ``signum`` to the
    command (or its whole process group, as Ctrl-C in a terminal does)."""
    (tmp_path / "s.toml").write_text(SWEEP)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "formation_blocks.analysis.cli", "sweep", "s.toml",
           "--out", str(out), "--workers", "2", "--no-figures"]  # fmt: skip
    proc = subprocess.Popen(cmd, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)  # fmt: skip
    driver = psutil.Process(proc.pid)
    seen: list[psutil.Process] = []
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        seen = _descendants(driver)
        servers = [p for p in seen if "forkserver" in " ".join(_cmdline(p))]
        if servers and (when == "forkserver" or _descendants(servers[0])):
            break
        time.sleep(0.005)
    assert proc.poll() is None, "the sweep ended before its cluster started"
    seen = _descendants(driver)
    sent = time.monotonic()
    if group:
        os.killpg(proc.pid, signum)
    else:
        os.kill(proc.pid, signum)
    stdout, stderr = proc.communicate(timeout=120)
    took = time.monotonic() - sent
    print(f"{signal.Signals(signum).name} to the {'group' if group else 'command'} when the "
          f"{when} appeared: exit {proc.returncode} {took:.2f} s later, "
          f"{len(seen)} processes under it")  # fmt: skip
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and not all(_gone(p) for p in seen):
        time.sleep(0.05)
    return proc.returncode, stderr, seen, out


def _cmdline(proc: psutil.Process) -> list[str]:
    try:
        return proc.cmdline()
    except psutil.Error:
        return []


@pytest.mark.slow
@pytest.mark.parametrize(
    ("signum", "group", "when", "status", "line"),
    [
        (signal.SIGINT, True, "forkserver", 130, "interrupted"),
        (signal.SIGTERM, False, "worker", 143, "terminated"),
    ],
    ids=["ctrl-c-while-the-workers-import", "sigterm-while-a-worker-starts"],
)
def test_a_signal_while_the_cluster_starts_ends_the_sweep_cleanly(
    tmp_path, signum, group, when, status, line
):
    code, stderr, seen, out = _signal_while_starting(tmp_path, signum, group, when)
    assert code == status, stderr[-3000:]
    assert stderr.strip() == f"formation-blocks sweep: {line}", stderr[-3000:]
    assert seen and all(_gone(p) for p in seen), [p.pid for p in seen if not _gone(p)]
    assert not out.exists(), sorted(p.name for p in out.rglob("*"))  # nothing was stored


def test_worker_processes_only_where_they_pay(monkeypatch):
    """One worker per idle core, at most one per chunk; this process for a small sweep or
    a busy machine; ``--workers`` decides alone. The machine's load is set here."""
    monkeypatch.setattr(local, "_machine_workers", lambda: 4)
    counts = {}
    for load in (0.0, 1.2, 2.6, 3.6, 8.0):
        monkeypatch.setattr(local, "_load", lambda load=load: load)
        counts[load] = local.local_workers(1000, 20)
        assert local.local_workers(local.SMALL_SWEEP, 20) == 1  # a small sweep: here
        assert local.local_workers(1000, 3) == min(3, counts[load])  # one per chunk
        assert local.local_workers(1000, 20, workers=3) == 3  # asked for: given
    assert counts == {0.0: 4, 1.2: 3, 2.6: 1, 3.6: 1, 8.0: 1}
    assert local.local_workers(1000, 2, workers=8) == 2


SMALL = 'base = "thesis"\n[fixed]\n"run.duration" = 0.6\n[grid]\n"gains.k1x" = [0.2, 0.3]\n'


# two real sweeps, the second a resume
@pytest.mark.slow
def test_a_finished_resume_checks_the_store_and_starts_nothing(tmp_path, capsys):
    """A resume with nothing to run starts no cluster (even with --workers 2) and draws
    no figure again; damage to a chunk is still found, its runs rerun, the figures
    redrawn, and the store ends as it was."""
    (tmp_path / "s.toml").write_text(SMALL)
    out = tmp_path / "out"
    argv = ["sweep", str(tmp_path / "s.toml"), "--out", str(out), "--workers", "2"]
    assert cli.main(argv[:-2]) == 0
    stamp = (out / "figures" / ".drawn-from").read_text()
    drawn = {p.name: p.stat().st_mtime_ns for p in (out / "figures").iterdir()}
    summary = (out / "summary.md").read_text()
    before = inspect(out / "results.zarr").good
    assert cli.main([*argv, "--resume"]) == 0
    call = json.loads((out / "sweep.json").read_text())["calls"][-1]
    assert call["mode"] == "nothing to run" and call["runs_stored"] == 2
    assert {p.name: p.stat().st_mtime_ns for p in (out / "figures").iterdir()} == drawn
    chunk = sorted((out / "results.zarr" / "J_total").glob("[0-9]*"))[0]
    chunk.write_bytes(b"garbled")
    assert cli.main([*argv[:-2], "--resume"]) == 0  # the damaged runs run again, here
    call = json.loads((out / "sweep.json").read_text())["calls"][-1]
    assert call["mode"] == "in-process" and call["runs_this_call"] == call["runs_damaged"] > 0
    assert inspect(out / "results.zarr").good == before
    assert (out / "figures" / ".drawn-from").read_text() != stamp  # drawn again
    assert (out / "summary.md").read_text().splitlines()[:3] == summary.splitlines()[:3]
    assert (
        capsys.readouterr().out.splitlines()
        == ["2 of 2 runs stored in " + str(out / "results.zarr")] * 3
    )
