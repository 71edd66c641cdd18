"""The sweep store knows when it is damaged: checksums, repair, atomic creation, run plans."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from formation_blocks.sweeps.manifest import MANIFEST
from formation_blocks.sweeps.runner import SweepError, check_store, sweep

xr = pytest.importorskip("xarray")

SPEC = {
    "name": "store",
    "fixed": {"run.duration": 1.0},
    "chunk_size": 2,
    "grid": {"correction.enabled": [True, False], "gains.k1x": [0.3, 0.35]},
}
N_RUNS = 4
STORE = "results.zarr"


def _toml(spec: dict) -> str:
    from formation_blocks.sweeps.plan import _toml_value

    lines = [f"{k} = {_toml_value(v)}" for k, v in spec.items() if not isinstance(v, dict)]
    for table in ("fixed", "grid"):
        lines.append(f"[{table}]")
        lines += [f'"{k}" = {_toml_value(v)}' for k, v in spec[table].items()]
    return "\n".join(lines) + "\n"


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An undamaged run of the sweep: its folder and its dataset."""
    out = tmp_path_factory.mktemp("reference")
    ds = sweep(SPEC, out, workers=1).load()
    assert bool(ds["done"].all()) and np.isfinite(ds["J_total"]).all()
    return out, ds


@pytest.fixture
def damaged(reference, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(reference[0], out)
    return out


def _last_call(out: Path) -> dict:
    return json.loads((out / "sweep.json").read_text())["calls"][-1]


def _same(out: Path, reference) -> None:
    xr.testing.assert_identical(xr.open_zarr(out / STORE).load(), reference[1])
    assert check_store(out).runs_stored == N_RUNS and check_store(out).problem is None


def _garble(path: Path) -> None:
    data = bytearray(path.read_bytes())
    for i in range(0, len(data), 3):
        data[i] ^= 0x5A
    path.write_bytes(bytes(data))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: max(1, path.stat().st_size // 2)])


# --------------------------------------------------------------------------- data damage


@pytest.mark.parametrize(
    "damage, runs",
    [
        (lambda s: (s / "J_total" / "1").unlink(), (2, 4)),  # a deleted chunk
        (lambda s: _truncate(s / "position_error" / "0.0.0"), (0, 2)),
        (lambda s: _garble(s / "J_r" / "1.0"), (2, 4)),
        (lambda s: _garble(s / "scenario" / "0"), (0, 2)),  # a string array's chunk
        (lambda s: (s / "done" / "1").unlink(), (2, 4)),
    ],
    ids=["deleted chunk", "truncated chunk", "garbled chunk", "garbled text chunk", "done flags"],
)
def test_resume_reruns_exactly_the_runs_whose_data_do_not_check(reference, damaged, damage, runs):
    damage(damaged / STORE)
    report = check_store(damaged)
    assert report.problem is None and report.damaged == [runs]
    assert report.runs_stored == N_RUNS - (runs[1] - runs[0])  # never "4 of 4" now
    sweep(SPEC, damaged, workers=1, resume=True)
    call = _last_call(damaged)
    assert call["runs_this_call"] == runs[1] - runs[0] == call["runs_damaged"]
    assert call["runs_stored"] == N_RUNS
    _same(damaged, reference)


def test_a_garbled_record_of_the_manifest_reruns_its_chunk(reference, damaged):
    journal = damaged / STORE / MANIFEST
    lines = journal.read_bytes().split(b"\n")
    lines[-2] = lines[-2][: len(lines[-2]) // 2]  # the last chunk's record, torn
    journal.write_bytes(b"\n".join(lines))
    assert check_store(damaged).runs_stored == 2
    sweep(SPEC, damaged, workers=1, resume=True)
    assert _last_call(damaged)["runs_this_call"] == 2
    _same(damaged, reference)


def test_the_cli_never_counts_a_missing_value_as_stored(reference, damaged, tmp_path):
    (damaged / STORE / "J_total" / "0").unlink()
    file = tmp_path / "s.toml"
    file.write_text(_toml(SPEC))
    from formation_blocks.analysis.cli import main

    assert main(["sweep", str(file), "--out", str(damaged), "--resume", "--no-figures"]) == 0
    _same(damaged, reference)


# --------------------------------------------------------------------------- metadata damage


def _rmtree(path: Path) -> None:
    shutil.rmtree(path)


@pytest.mark.parametrize(
    "damage, what, rerun",
    [
        (lambda s: _rmtree(s / "J_total"), "J_total/.zarray is missing", 4),
        (lambda s: _garble(s / "J_total" / ".zarray"), "J_total/.zarray does not match", 0),
        (lambda s: _truncate(s / "J_r" / ".zattrs"), "J_r/.zattrs does not match", 0),
        (lambda s: _garble(s / ".zattrs"), ".zattrs does not match", 0),
        (lambda s: _garble(s / ".zgroup"), ".zgroup does not match", 0),
        (lambda s: (s / ".zmetadata").unlink(), ".zmetadata is missing", 0),
        (lambda s: _garble(s / "gains.k1x" / "0"), "gains.k1x/0 does not match", 0),  # a coord
    ],
    ids=[
        "deleted array",
        "garbled .zarray",
        "truncated array .zattrs",
        "garbled root .zattrs",
        "garbled .zgroup",
        "deleted consolidated metadata",
        "garbled coordinate",
    ],
)
def test_damaged_metadata_is_refused_and_repair_reruns_only_damaged_runs(
    reference, damaged, damage, what, rerun
):
    damage(damaged / STORE)
    with pytest.raises(SweepError, match="--repair") as err:
        sweep(SPEC, damaged, workers=1, resume=True)
    message = str(err.value)
    assert "\n" not in message and what in message and str(damaged) in message
    sweep(None, damaged, workers=1, repair=True)  # the sweep from the store's manifest
    assert _last_call(damaged)["runs_this_call"] == rerun
    _same(damaged, reference)
    assert not [p for p in damaged.iterdir() if p.name.startswith(".")]  # no temporary folder


@pytest.mark.slow
def test_repair_keeps_the_good_chunks_of_a_store_damaged_twice(reference, damaged, tmp_path):
    store = damaged / STORE
    (store / "J_alpha" / "1.0").unlink()
    _garble(store / "max_position_error" / ".zarray")
    file = tmp_path / "s.toml"
    file.write_text(_toml(SPEC))
    proc = subprocess.run(
        [sys.executable, "-m", "formation_blocks.analysis.cli", "sweep", str(file),
         "--out", str(damaged), "--resume", "--no-figures"],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "max_position_error/.zarray" in proc.stderr and "--repair" in proc.stderr
    proc = subprocess.run(
        [sys.executable, "-m", "formation_blocks.analysis.cli", "sweep", "--repair",
         str(damaged), "--no-figures"],
        capture_output=True, text=True, timeout=240,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.startswith(f"{N_RUNS} of {N_RUNS} runs stored")
    assert _last_call(damaged)["runs_this_call"] == 2
    _same(damaged, reference)


@pytest.mark.parametrize(
    "damage", [lambda s: (s / MANIFEST).unlink(), lambda s: _garble(s / MANIFEST)],
    ids=["deleted manifest", "garbled manifest"],
)  # fmt: skip
def test_a_store_without_a_manifest_is_refused(damaged, damage):
    damage(damaged / STORE)
    with pytest.raises(SweepError, match="none of its runs can be trusted"):
        sweep(SPEC, damaged, workers=1, resume=True)
    with pytest.raises(SweepError, match="cannot be repaired from itself"):
        sweep(None, damaged, workers=1, repair=True)


# --------------------------------------------------------------------------- run plans


def test_a_store_of_another_sweep_is_refused(damaged):
    other = {**SPEC, "grid": {**SPEC["grid"], "gains.k1x": [0.3, 0.36]}}
    with pytest.raises(SweepError, match="holds another sweep"):
        sweep(other, damaged, workers=1, resume=True)
    with pytest.raises(SweepError, match="holds another sweep"):
        sweep(other, damaged, workers=1, repair=True)


def test_a_sweep_file_with_its_axes_reordered_is_refused(damaged, tmp_path):
    reordered = {**SPEC, "grid": dict(reversed(list(SPEC["grid"].items())))}
    file = tmp_path / "reordered.toml"
    file.write_text(_toml(reordered))
    before = (damaged / STORE / MANIFEST).read_bytes()
    with pytest.raises(SweepError, match="numbered differently.*gains.k1x, correction.enabled"):
        sweep(file, damaged, workers=1, resume=True)
    assert (damaged / STORE / MANIFEST).read_bytes() == before  # nothing written
    same = tmp_path / "same.toml"
    same.write_text(_toml(SPEC))
    sweep(same, damaged, workers=1, resume=True)  # the file in the stored order resumes
    assert _last_call(damaged)["runs_this_call"] == 0


# --------------------------------------------------------------------------- real SIGKILLs


def _killed(out: Path, patch: str) -> None:
    """Run the sweep in a child process that SIGKILLs itself at the point ``patch`` picks."""
    script = "import os, signal\nfrom formation_blocks.sweeps import manifest, runner, store\n"
    script += textwrap.dedent(patch)
    script += f"\nrunner.sweep({SPEC!r}, {str(out)!r}, workers=1)\n"
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=240)  # fmt: skip
    assert proc.returncode == -signal.SIGKILL, proc.stderr


KILL = "os.kill(os.getpid(), signal.SIGKILL)"


# Each real SIGKILL is end to end: a sweep in a fresh process, killed, then the sweep again in
# this one; they are slow. The damaged stores above are the fast loop's cases of the same.
@pytest.mark.slow
@pytest.mark.parametrize(
    "patch",
    [
        f"store._publish = lambda built, path: {KILL}",  # built whole, not yet in place
        f"manifest.static_files = lambda *a: {KILL}",  # arrays written, no manifest yet
    ],
    ids=["before the rename", "before the manifest"],
)
def test_sigkill_during_creation_leaves_nothing_half_made(reference, tmp_path, patch):
    out = tmp_path / "out"
    _killed(out, patch)
    assert not (out / STORE).exists()
    sweep(SPEC, out, workers=1)  # a fresh run, no "exists: pass --resume"
    assert sorted(p.name for p in out.iterdir()) == [STORE, "sweep.json"]  # leftovers cleared
    _same(out, reference)


@pytest.mark.parametrize(
    "patch",
    [
        pytest.param(
            f"""
        write_all, calls = store._write_all, []
        def half(arrays, start, stop):
            calls.append(start)
            if len(calls) == 2:  # the second chunk: half its arrays written
                write_all(arrays[: len(arrays) // 2], start, stop)
                {KILL}
            write_all(arrays, start, stop)
        store._write_all = half
        """,
            marks=pytest.mark.slow,
        ),
        pytest.param(
            f"""
        append = manifest.append
        def record(store, entry):
            if entry["kind"] == "chunk" and entry["runs"][0] == 2:  # data written, unrecorded
                {KILL}
            append(store, entry)
        manifest.append = record
        """,
            marks=pytest.mark.slow,
        ),
    ],
    ids=["half the arrays written", "before its record"],
)
def test_sigkill_during_a_chunk_write_resumes_to_the_same_store(reference, tmp_path, patch):
    out = tmp_path / "out"
    _killed(out, patch)
    report = check_store(out)
    assert report.problem is None and report.runs_stored == 2
    sweep(SPEC, out, workers=1, resume=True)
    assert _last_call(out)["runs_this_call"] == 2
    _same(out, reference)


@pytest.mark.slow
def test_sigkill_while_arrays_are_added_is_refused_and_repaired(reference, tmp_path):
    out = tmp_path / "out"
    _killed(out, f"""
        append = manifest.append
        def record(store, entry):
            if entry["kind"] == "metadata":  # new metric arrays written, not yet recorded
                {KILL}
            append(store, entry)
        manifest.append = record
        """)  # fmt: skip
    with pytest.raises(SweepError, match="--repair"):
        sweep(SPEC, out, workers=1, resume=True)
    sweep(None, out, workers=1, repair=True)
    assert _last_call(out)["runs_this_call"] == N_RUNS
    _same(out, reference)


def test_a_store_is_not_repaired_when_there_is_none(tmp_path):
    with pytest.raises(SweepError, match="no store"):
        sweep(None, tmp_path, workers=1, repair=True)
    assert not os.listdir(tmp_path)


def test_a_second_sweep_into_a_busy_folder_is_refused_at_once(tmp_path):
    """The output folder is locked while a sweep writes into it: a second sweep (here the
    lock held as another process's sweep holds it) is refused in one line, changing nothing."""
    from formation_blocks.sweeps import runner

    out = tmp_path / "out"
    with runner._locked(out):
        with pytest.raises(SweepError, match="another sweep is writing into this folder") as err:
            sweep(SPEC, out, workers=1)
        assert "\n" not in str(err.value)
        assert list(out.iterdir()) == []
    sweep(SPEC, out, workers=1)  # the lock ends with its holder
    assert check_store(out).runs_stored == N_RUNS


def test_a_sweep_that_fails_before_its_first_run_leaves_nothing(tmp_path, monkeypatch):
    """A cluster that cannot be used (the connection fails after the address check) leaves
    no store behind: the rerun is a fresh sweep, not "exists: pass --resume"."""
    from formation_blocks.sweeps import dask as sweeps_dask

    def unreachable(*args, **kwargs):
        raise OSError("Timed out trying to connect to tcp://127.0.0.1:1")

    monkeypatch.setattr(sweeps_dask, "_execute_dask", unreachable)
    out = tmp_path / "out"
    with pytest.raises(OSError, match="Timed out"):
        sweep(SPEC, out, workers=2)
    assert not out.exists()
    (tmp_path / "kept").mkdir()  # a folder the user made stays, empty
    with pytest.raises(OSError):
        sweep(SPEC, tmp_path / "kept", workers=2)
    assert list((tmp_path / "kept").iterdir()) == []
