"""analysis.atomic_output_dir: DIR is left exactly as it was when a run fails."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from formation_blocks import analysis
from formation_blocks.analysis import (
    InputError,
    OutputError,
    atomic_output_dir,
    check_output_dir,
    deferred_signals,
)


def snapshot(folder: Path) -> dict[str, bytes | None]:
    """Every path below ``folder`` with its content (None for a folder)."""
    if not folder.exists():
        return {}
    return {
        str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None)
        for p in sorted(folder.rglob("*"))
    }


def debris(parent: Path) -> list[str]:
    return sorted(p.name for p in parent.iterdir() if ".partial-" in p.name)


def write_products(tmp: Path, tag: str) -> None:
    for name in ("a.png", "b.png", "positions.png", "summary.json"):
        (tmp / name).write_text(f"{tag} {name}\n")


@pytest.fixture
def existing(tmp_path) -> Path:
    out = tmp_path / "out"
    out.mkdir()
    write_products(out, "old")
    (out / "notes.txt").write_text("mine\n")
    return out


def test_new_folder_appears_complete(tmp_path):
    out = tmp_path / "new" / "out"
    with atomic_output_dir(out) as tmp:
        assert tmp.parent == out.parent and tmp.name.startswith(".out.partial-")
        write_products(tmp, "new")
    assert sorted(p.name for p in out.iterdir()) == [
        "a.png",
        "b.png",
        "positions.png",
        "summary.json",
    ]
    assert debris(out.parent) == []


def test_existing_folder_keeps_other_files(existing):
    with atomic_output_dir(existing) as tmp:
        write_products(tmp, "new")
    assert (existing / "summary.json").read_text() == "new summary.json\n"
    assert (existing / "notes.txt").read_text() == "mine\n"
    assert debris(existing.parent) == []


@pytest.mark.parametrize("error", [RuntimeError("boom"), KeyboardInterrupt()])
def test_failure_leaves_the_folder_exactly_as_it_was(existing, error):
    before = snapshot(existing)
    with pytest.raises(type(error)), atomic_output_dir(existing) as tmp:
        write_products(tmp, "new")
        raise error
    assert snapshot(existing) == before
    assert debris(existing.parent) == []


def test_real_sigint_in_the_body(existing):
    before = snapshot(existing)
    with pytest.raises(KeyboardInterrupt), atomic_output_dir(existing) as tmp:
        write_products(tmp, "new")
        signal.raise_signal(signal.SIGINT)
        # the body runs on until Python handles it: with other threads running (the
        # suite's background jobs) that can be a few instructions later
        time.sleep(5)
    assert snapshot(existing) == before
    assert debris(existing.parent) == []


def test_failed_merge_changes_nothing(existing):
    """``mkdir -p X/positions.png/d`` made two figures new and summary.json old."""
    (existing / "positions.png").unlink()
    (existing / "positions.png" / "d").mkdir(parents=True)
    before = snapshot(existing)
    with pytest.raises(OutputError, match="'positions.png' exists as a folder"):
        with atomic_output_dir(existing) as tmp:
            write_products(tmp, "new")
    assert snapshot(existing) == before
    assert debris(existing.parent) == []
    # told the product names, it refuses before the work starts
    ran = []
    with pytest.raises(OutputError, match="nothing was written"):
        with atomic_output_dir(existing, ["a.png", "positions.png"]):
            ran.append(True)
    assert ran == []


def test_error_in_the_middle_of_the_merge_is_rolled_back(existing, monkeypatch):
    """An OSError on the third rename (a full disk, say): the first two are undone."""
    before = snapshot(existing)
    real = os.replace
    calls = []

    def replace(src, dst):
        calls.append(dst)
        if len(calls) == 5:  # after two products were moved in (2 renames each)
            raise OSError(28, "No space left on device")
        return real(src, dst)

    with pytest.raises(OutputError, match="left as it was"), atomic_output_dir(existing) as tmp:
        write_products(tmp, "new")
        monkeypatch.setattr(os, "replace", replace)
    monkeypatch.undo()
    assert snapshot(existing) == before
    assert debris(existing.parent) == []


@pytest.mark.parametrize("bad", ["", "   "])
def test_empty_output_name_is_an_error(bad, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(InputError, match="output folder is empty"):
        with atomic_output_dir(bad):
            pass
    assert list(tmp_path.iterdir()) == []


def test_unwritable_output_is_found_before_the_work(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    ran = []
    for out in (blocker, blocker / "sub", Path("/proc/formation-blocks-out")):
        with pytest.raises(InputError), atomic_output_dir(out):
            ran.append(out)
        with pytest.raises(InputError):
            check_output_dir(out)
    assert ran == []


def test_stale_partial_of_a_killed_run_is_removed(tmp_path):
    out = tmp_path / "out"
    dead = subprocess.Popen(["true"])
    dead.wait()
    stale = tmp_path / f".out.partial-{dead.pid}-abc"
    stale.mkdir()
    (stale / "fig.png").write_text("half")
    alive = tmp_path / f".out.partial-{os.getppid()}-xyz"  # a live process: not touched
    alive.mkdir()
    with atomic_output_dir(out) as tmp:
        write_products(tmp, "new")
    assert not stale.exists() and alive.exists()


def test_signals_are_held_back_while_products_move():
    caught = []
    old = signal.signal(signal.SIGINT, lambda *a: caught.append("late"))
    try:
        with deferred_signals():
            signal.raise_signal(signal.SIGINT)
            caught.append("body done")
        assert caught == ["body done", "late"]
    finally:
        signal.signal(signal.SIGINT, old)


# The writers load the real analysis/__init__.py under a bare formation_blocks package (its
# __init__ imports python-control and matplotlib, which these processes do not need).
WRITER = textwrap.dedent(
    """
    import sys, time, types
    from pathlib import Path
    package = types.ModuleType("formation_blocks")
    package.__path__ = [ANALYSIS_PARENT]
    sys.modules["formation_blocks"] = package
    from formation_blocks.analysis import atomic_output_dir
    tag, root, trials = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
    for k in range(trials):
        go = root / f"go{k}"
        while not go.exists():
            time.sleep(0.0005)
        with atomic_output_dir(root / f"out{k}") as tmp:
            for name in ("a.png", "b.png", "c.png", "positions.png", "summary.json"):
                (tmp / name).write_text(tag)
        (root / f"done{k}.{tag}").touch()
    """
).replace("ANALYSIS_PARENT", repr(str(Path(analysis.__file__).parent.parent)))


@pytest.mark.slow
@pytest.mark.parametrize("start", ["new", "existing"])
def test_two_concurrent_writers(tmp_path, start):
    """39 of 200 pairs failed with 'Directory not empty', 2 of 200 mixed files."""
    trials = 40
    if start == "existing":
        for k in range(trials):
            (tmp_path / f"out{k}").mkdir()
            write_products(tmp_path / f"out{k}", "old")
    writers = [
        subprocess.Popen(
            [sys.executable, "-c", WRITER, tag, str(tmp_path), str(trials)],
            stderr=subprocess.PIPE,
            text=True,
        )
        for tag in "AB"
    ]
    time.sleep(1.0)
    for k in range(trials):
        (tmp_path / f"go{k}").touch()
        deadline = time.monotonic() + 120
        while len(list(tmp_path.glob(f"done{k}.*"))) < 2 and time.monotonic() < deadline:
            assert all(w.poll() is None for w in writers), [w.stderr.read() for w in writers]
            time.sleep(0.001)
    for w in writers:
        assert w.wait(timeout=60) == 0, w.stderr.read()
    for k in range(trials):
        out = tmp_path / f"out{k}"
        tags = {
            (out / n).read_text()
            for n in ("a.png", "b.png", "c.png", "positions.png", "summary.json")
        }
        assert tags in ({"A"}, {"B"}), (k, tags)  # one run's complete set, never a mix
    assert debris(tmp_path) == []
