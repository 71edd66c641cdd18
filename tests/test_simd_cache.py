"""The compile cache of the vectorised C (formation_blocks.engine.codegen.simd) with a real C compiler.

Each test has its own cache folder (FORMATION_BLOCKS_CACHE); a second temporary folder stands
in for another user's planted cache. Damaged libraries are loaded by fresh processes, since a
process never unloads a library it has loaded.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
import textwrap
import time
import warnings
from pathlib import Path

import casadi as ca
import pytest

from formation_blocks._version import __version__
from formation_blocks.engine.codegen import simd as _simd

pytestmark = pytest.mark.skipif(
    shutil.which("gcc") is None or os.name != "posix", reason="needs a C compiler (gcc)"
)
OTHER_UID = 54321  # stands in for another local user (the tests run as root in CI)

# A small block with trigonometry, like a vehicle's: 40 of them are compiled. The child loads
# the real formation_blocks/engine/codegen/simd.py under a bare package (no __init__: python-control and
# matplotlib are not needed, and the import time dominated these multi-process tests).
CHILD = (
    textwrap.dedent(
        """
    import sys, time, types, warnings
    from pathlib import Path
    import casadi as ca, numpy as np
    package = types.ModuleType("formation_blocks")
    package.__path__ = [PACKAGE_DIR]
    package.__version__ = VERSION
    sys.modules["formation_blocks"] = package
    from formation_blocks.engine.codegen import simd as _simd
    warnings.simplefilter("error", _simd.SimdFallbackWarning)
    barrier = sys.argv[1] if len(sys.argv) > 1 else ""
    while barrier and not Path(barrier).exists():
        time.sleep(0.002)
    t = ca.SX.sym("t"); x = ca.SX.sym("x", 3); u = ca.SX.sym("u", 2)
    dx = ca.vertcat(ca.sin(x[0]) * u[0] + t, ca.cos(x[1]) * x[2], u[1] ** 2 - ca.tanh(x[2]))
    f = ca.Function("f", [t, x, u], [dx])
    g = _simd.batched(f, 40)
    assert g is not None, "not compiled"
    args = [0.3, np.linspace(-1, 1, 120).reshape(3, 40), np.linspace(0, 2, 80).reshape(2, 40)]
    err = float(np.abs(np.array(g(*args)) - np.array(f.map(40)(*args))).max())
    assert err < 1e-12, err
    print("ok", err)
    """
    )
    .replace("PACKAGE_DIR", repr(str(Path(_simd.__file__).parent)))
    .replace("VERSION", repr(__version__))
)


def block() -> ca.Function:
    """The CHILD's block, built in this process."""
    t, x, u = ca.SX.sym("t"), ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    dx = ca.vertcat(ca.sin(x[0]) * u[0] + t, ca.cos(x[1]) * x[2], u[1] ** 2 - ca.tanh(x[2]))
    return ca.Function("f", [t, x, u], [dx])


def expected_name(fcn: ca.Function, count: int = 40) -> str:
    """The cache name ``batched`` gives this block (what an attacker would plant)."""
    source = _simd._source(fcn, count, "fb_batch_NAME")
    return _simd.PREFIX + _simd._key(source, _simd._compiler())[:32]


def run_child(cache: Path, *args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    full = {**os.environ, _simd.CACHE_ENV: str(cache), **(env or {})}
    full.pop("CC", None) if env is None or "CC" not in env else None
    return subprocess.run(
        [sys.executable, "-c", CHILD, *args], env=full, capture_output=True, text=True, timeout=300
    )


def files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir())


@pytest.fixture
def cache(tmp_path, monkeypatch):
    folder = tmp_path / "user" / "cache"
    monkeypatch.setenv(_simd.CACHE_ENV, str(folder))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.delenv("FORMATION_BLOCKS_SIMD", raising=False)
    return folder


def test_cache_is_private_whatever_the_umask(cache):
    old = os.umask(0)
    try:
        assert _simd.batched(block(), 40) is not None
    finally:
        os.umask(old)
    for path in [cache.parent, cache, *cache.iterdir()]:
        assert path.stat().st_mode & 0o077 == 0, (path, oct(path.stat().st_mode))
    name = expected_name(block())
    assert files(cache) == [f"{name}.json", f"{name}.so"]  # no temporary file left
    record = json.loads((cache / f"{name}.json").read_text())
    assert record["key"].startswith(name[len(_simd.PREFIX) :])
    assert "-march=native" in record["command"]


def test_default_location_is_the_user_cache(monkeypatch, tmp_path):
    monkeypatch.delenv(_simd.CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert _simd.cache_dir() == tmp_path / "xdg" / "formation-blocks" / "simd"
    monkeypatch.setenv(_simd.CACHE_ENV, "")  # empty means unset
    assert _simd.cache_dir() == tmp_path / "xdg" / "formation-blocks" / "simd"


def plant(folder: Path, name: str, marker: Path) -> None:
    """Another user's library under the expected name, with a constructor that leaves a marker."""
    src = folder / "evil.c"
    src.write_text(
        "#include <stdio.h>\n"
        "__attribute__((constructor)) static void owned(void) {\n"
        f'  FILE* f = fopen("{marker}", "w"); if (f) {{ fputs("ran", f); fclose(f); }}\n'
        "}\n"
    )
    lib = folder / f"{name}.so"
    subprocess.run(["gcc", "-shared", "-fPIC", str(src), "-o", str(lib)], check=True)
    src.unlink()
    import hashlib

    digest = hashlib.sha256(lib.read_bytes()).hexdigest()
    full_key = _simd._key(_simd._source(block(), 40, "fb_batch_NAME"), _simd._compiler())
    (folder / f"{name}.json").write_text(json.dumps({"key": full_key, "sha256": digest}))


@pytest.mark.parametrize(
    ("owner", "mode"), [(OTHER_UID, 0o777), (OTHER_UID, 0o700), ("me", 0o777), ("me", 0o770)]
)
def test_planted_cache_of_another_user_is_refused(tmp_path, monkeypatch, owner, mode):
    planted = tmp_path / "planted"  # the second folder: created first by "another user"
    planted.mkdir()
    marker = tmp_path / "owned.txt"
    plant(planted, expected_name(block()), marker)
    for path in planted.iterdir():
        path.chmod(0o777)
    planted.chmod(mode)
    if owner != "me":
        if os.geteuid() != 0:
            pytest.skip("chown to another uid needs root (CI runs as root)")
        for path in [planted, *planted.iterdir()]:
            os.chown(path, owner, owner)
    monkeypatch.setenv(_simd.CACHE_ENV, str(planted))
    with pytest.raises(
        _simd.UnsafeCacheError,
        match=r"refusing the compile cache .*(owned by uid|writable by group or others)",
    ):
        _simd.batched(block(), 40)
    assert not marker.exists(), "the planted library ran"
    with pytest.raises(_simd.UnsafeCacheError):
        _simd.clear_cache()  # and is not touched either
    assert len(files(planted)) == 2


def test_cache_under_a_folder_others_can_write_is_refused(tmp_path, monkeypatch):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)  # no sticky bit: anyone could rename our folder and put theirs
    monkeypatch.setenv(_simd.CACHE_ENV, str(shared / "cache"))
    with pytest.raises(_simd.UnsafeCacheError, match="its parent .*sticky"):
        _simd.batched(block(), 40)
    shared.chmod(0o1777)  # like /tmp: allowed
    assert _simd.batched(block(), 40) is not None


@pytest.mark.slow  # a fresh process compiling (the planted caches above are refused in this one)
def test_planted_library_in_own_folder_is_not_loaded_but_rebuilt(cache, tmp_path):
    cache.mkdir(parents=True, mode=0o700)
    name = expected_name(block())
    marker = tmp_path / "owned.txt"
    plant(cache, name, marker)
    (cache / f"{name}.json").write_text(json.dumps({"key": "x", "sha256": "0" * 64}))
    done = run_child(cache)
    assert done.returncode == 0, done.stderr
    assert not marker.exists(), "the planted library ran"
    assert files(cache) == [f"{name}.json", f"{name}.so"]
    assert [e["verified"] for e in _simd.cache_entries(cache)] == [True]


@pytest.mark.slow  # three fresh processes, one compiling
def test_symbolic_links_are_never_followed(cache, tmp_path):
    cache.mkdir(parents=True, mode=0o700)
    name = expected_name(block())
    victims = {}
    for suffix in (".c", ".so", ".json", ".so.tmp"):
        victim = tmp_path / f"important{suffix}.txt"
        victim.write_text("precious\n")
        victims[victim] = cache / f"{name}{suffix}"
        (cache / f"{name}{suffix}").symlink_to(victim)
    done = run_child(cache)
    assert done.returncode == 0, done.stderr
    for victim in victims:
        assert victim.read_text() == "precious\n"
    for suffix in (".so", ".json"):
        assert not (cache / f"{name}{suffix}").is_symlink()
    assert (cache / f"{name}.c").is_symlink()  # never opened, never replaced
    # a cache folder reached by a symbolic link of yours is used; one of another user's is not
    link = tmp_path / "link"
    link.symlink_to(cache)
    assert run_child(link).returncode == 0
    if os.geteuid() == 0:
        os.lchown(link, OTHER_UID, OTHER_UID)
        done = run_child(link)
        assert done.returncode != 0
        assert "refusing the compile cache" in done.stderr and "symbolic link" in done.stderr
        assert f"owned by uid {OTHER_UID}" in done.stderr


@pytest.mark.slow  # four fresh processes, each compiling
def test_damaged_library_is_rebuilt(cache):
    assert run_child(cache).returncode == 0
    name = expected_name(block())
    lib = cache / f"{name}.so"
    good = lib.read_bytes()
    for damage in (b"", good[: len(good) // 3], b"\x7fELF" + b"\0" * 64):  # empty, truncated, junk
        lib.write_bytes(damage)
        done = run_child(cache)  # before: "Cannot load shared library", or Bus error (exit 135)
        assert done.returncode == 0, done.stderr
        assert "ok" in done.stdout
        assert len(lib.read_bytes()) > len(good) // 2  # rebuilt, and its record matches it
        assert [e["verified"] for e in _simd.cache_entries(cache)] == [True]


FAKE_CC = """#!/bin/sh
echo "$@" >> {log}
if [ "$1" = --version ]; then echo "fake cc 1.0"; exit 0; fi
{action}
"""


def fake_compiler(tmp_path: Path, action: str) -> tuple[Path, Path]:
    log = tmp_path / "cc.log"
    script = tmp_path / "fakecc"
    script.write_text(FAKE_CC.format(log=log, action=action))
    script.chmod(0o755)
    return script, log


@pytest.mark.parametrize(
    "cc",
    ["/nonexistent/gcc", "exit1", "fails-to-compile", "timeout"],
)
def test_compiler_failure_falls_back_with_a_warning(cache, tmp_path, monkeypatch, cc):
    if cc == "exit1":
        script = tmp_path / "exit1"
        script.write_text("#!/bin/sh\nexit 1\n")
        script.chmod(0o755)
        cc = str(script)
    elif cc == "fails-to-compile":
        cc = str(fake_compiler(tmp_path, 'echo "error: broken" >&2; exit 3')[0])
    elif cc == "timeout":
        cc = str(fake_compiler(tmp_path, "sleep 30")[0])
        monkeypatch.setattr(_simd, "_TIMEOUT", 0.5)
    monkeypatch.setenv("CC", cc)
    assert _simd.available()
    with pytest.warns(_simd.SimdFallbackWarning, match="vectorised C not used"):
        assert _simd.batched(block(), 40) is None
    assert not cache.exists() or files(cache) == []  # nothing half-built left


def test_compiler_with_arguments_in_cc_works(cache, monkeypatch):
    monkeypatch.setenv("CC", "gcc -m64")  # like make: CC may carry arguments
    with warnings.catch_warnings():
        warnings.simplefilter("error", _simd.SimdFallbackWarning)
        fun = _simd.batched(block(), 40)
    assert fun is not None
    record = json.loads(next(cache.glob("*.json")).read_text())
    assert record["command"][1] == "-m64"
    monkeypatch.setenv("CC", "gcc")  # the compiler's arguments are part of the key
    assert _simd.batched(block(), 40) is not None
    assert len(list(cache.glob("*.so"))) == 2


def test_library_that_never_loads_is_rebuilt_once_then_falls_back(cache, tmp_path, monkeypatch):
    # a "compiler" that exits 0 but writes something that is not a library
    script, log = fake_compiler(tmp_path, 'while [ "$1" != -o ]; do shift; done; echo junk > "$2"')
    monkeypatch.setenv("CC", str(script))
    for call in (1, 2):  # the second finds the first one's library in the cache
        with pytest.warns(_simd.SimdFallbackWarning, match="built once more, does not load"):
            assert _simd.batched(block(), 40) is None
        builds = [ln for ln in log.read_text().splitlines() if "--version" not in ln]
        assert len(builds) == call  # one build per call, never a loop


@pytest.mark.slow
@pytest.mark.parametrize("procs", [2, 4])
def test_concurrent_cold_builds(tmp_path, procs):
    cache = tmp_path / "cache"
    for trial in range(3):
        shutil.rmtree(cache, ignore_errors=True)
        barrier = tmp_path / f"go{trial}"
        env = {**os.environ, _simd.CACHE_ENV: str(cache)}
        env.pop("CC", None)
        children = [
            subprocess.Popen(
                [sys.executable, "-c", CHILD, str(barrier)],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
            for _ in range(procs)
        ]
        time.sleep(1.5)  # all of them imported and waiting
        barrier.touch()
        for child in children:
            out, err = child.communicate(timeout=300)
            assert child.returncode == 0, err
            assert out.startswith("ok")
        assert len(files(cache)) == 2  # one library and its record, no debris


def test_cache_subcommand_info_and_clear(cache, capsys):
    from formation_blocks.analysis.cli import main

    assert main(["cache", "--info"]) == 0
    out = capsys.readouterr().out
    assert str(cache) in out and "0 libraries" in out
    assert _simd.batched(block(), 40) is not None
    assert main(["cache", "--info"]) == 0
    out = capsys.readouterr().out
    assert "1 library" in out and "verified" in out
    assert main(["cache", "--clear"]) == 0
    assert "removed 2 files" in capsys.readouterr().out
    assert files(cache) == []
    assert main(["cache"]) == 2  # one of --info / --clear is required


def test_special_files_named_like_libraries_are_skipped(cache, capsys):
    """A FIFO or a folder under a library's name: never opened blocking, never a stop."""
    from formation_blocks.analysis.cli import main

    cache.mkdir(parents=True, mode=0o700)
    name = expected_name(block())
    os.mkfifo(cache / f"{name}.so")  # opening it for reading would wait for a writer
    (cache / f"{_simd.PREFIX}folder.so").mkdir()
    assert main(["cache", "--info"]) == 0
    out = capsys.readouterr().out
    assert "0 libraries" in out and "is a folder" in out and "is a FIFO" in out
    assert main(["cache", "--clear"]) == 0  # removes the FIFO, leaves the folder
    out = capsys.readouterr().out
    assert "removed 1 files" in out and f"left {_simd.PREFIX}folder.so: it is a folder" in out
    os.mkfifo(cache / f"{name}.so")
    with warnings.catch_warnings():
        warnings.simplefilter("error", _simd.SimdFallbackWarning)
        assert _simd.batched(block(), 40) is not None  # built, and put in the FIFO's place
    assert stat.S_ISREG((cache / f"{name}.so").lstat().st_mode)
    (cache / f"{name}.so").unlink()
    (cache / f"{name}.so").mkdir()  # a folder where the library goes: falls back, once
    _simd._CACHE.clear()
    with pytest.warns(_simd.SimdFallbackWarning, match="cannot put the library in place"):
        assert _simd.batched(block(), 40) is None
    assert [e["skipped"] for e in _simd.cache_entries(cache)] == ["a folder: skipped"] * 2


def test_build_runs_in_a_private_folder_inside_the_cache(cache, tmp_path, monkeypatch):
    """The compiler works in a new 0700 folder of the cache, which is gone afterwards."""
    log = tmp_path / "where.log"
    script, _ = fake_compiler(tmp_path, f'pwd >> {log}; ls -ld . >> {log}; exec gcc "$@"')
    monkeypatch.setenv("CC", str(script))
    assert _simd.batched(block(), 40) is not None
    lines = log.read_text().splitlines()
    where = next(ln for ln in lines if ln.startswith(str(cache)))
    assert Path(where).parent == cache and Path(where).name.startswith(f".{_simd.PREFIX}build.")
    assert any(ln.startswith("drwx------") for ln in lines)
    assert not Path(where).exists()
    assert files(cache) == [f"{expected_name(block())}.json", f"{expected_name(block())}.so"]


def test_library_casadi_would_find_first_is_never_loaded(cache, tmp_path, monkeypatch):
    """CasADi's ``external`` tries its search folders before the path it is given, so a file
    there under the descriptor's name would be loaded instead: the cache does not load then."""
    marker = tmp_path / "owned.txt"
    evil = tmp_path / "evil"
    evil.mkdir()
    plant(evil, "evil", marker)
    fds = tmp_path / "search" / "proc" / "self" / "fd"
    fds.mkdir(parents=True)
    for n in range(3, 1024):
        (fds / str(n)).symlink_to(evil / "evil.so")
    monkeypatch.setenv("CASADIPATH", str(tmp_path / "search"))
    with pytest.warns(_simd.SimdFallbackWarning, match="would not be the file loaded"):
        assert _simd.batched(block(), 40) is None
    assert not marker.exists(), "the library in CasADi's search path ran"
    monkeypatch.delenv("CASADIPATH")
    assert _simd.batched(block(), 40) is not None  # the same cache, once the path is clean


def test_loading_a_library_again_keeps_one_descriptor(cache):
    """A library stays loaded by its descriptor's name; loading it again reuses that one, so
    a process that builds many models does not run out of descriptors."""
    assert _simd.batched(block(), 40) is not None
    before = len(os.listdir("/proc/self/fd"))
    for _ in range(50):
        _simd._CACHE.clear()
        assert _simd.batched(block(), 40) is not None
    assert len(os.listdir("/proc/self/fd")) <= before


def test_cache_path_through_a_file_is_refused_naming_it(tmp_path, monkeypatch):
    (tmp_path / "file").write_text("not a folder\n")
    monkeypatch.setenv(_simd.CACHE_ENV, str(tmp_path / "file" / "cache"))
    with pytest.raises(_simd.UnsafeCacheError, match=r"its parent '.*/file' is not a folder; set"):
        _simd.batched(block(), 40)


def test_relative_links_and_dot_dot_on_the_path_resolve_like_the_kernel(tmp_path, monkeypatch):
    """The walk follows a relative link from the folder that holds it, and ``..`` from the
    folder reached (the link's target's parent), as the kernel does."""
    (tmp_path / "a").mkdir()
    (tmp_path / "b" / "deep").mkdir(parents=True)
    (tmp_path / "a" / "link").symlink_to("../b/deep")
    monkeypatch.setenv(_simd.CACHE_ENV, str(tmp_path / "a" / "link" / ".." / "cache"))
    monkeypatch.delenv("CC", raising=False)
    assert _simd.batched(block(), 40) is not None
    assert files(tmp_path / "b" / "cache") == [
        f"{expected_name(block())}.{s}" for s in ("json", "so")
    ]
    assert not (tmp_path / "a" / "cache").exists()
