"""Attacks by a second local user on a sweep's Dask cluster and on the compile cache.

Each test creates a real second account (``useradd``; skipped with the reason where that
is not allowed) and runs the attacker as a real process of that account: a child of this
interpreter that imports what it needs and then drops to the other user's uid and gid for
good (the interpreter itself lives under a folder the other user cannot read). Nothing
is mocked: the victim is a real sweep with its real local cluster, or the real compile
cache with the real C compiler. The account is removed (``userdel -r``) at the end.
"""

from __future__ import annotations

import json
import os
import pwd
import secrets
import shutil
import stat
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

import pytest

from formation_blocks.engine.codegen import simd as _simd

ATTACK_SECONDS = 3.0  # how long the other user flips the link

# The first lines of every attacker: imports done as root, then the other user for good.
DROP = textwrap.dedent(
    """
    import json, os, sys, time
    def drop(uid, gid):
        os.setgroups([])
        os.setgid(gid)
        os.setuid(uid)
        assert os.getuid() == os.geteuid() == uid and os.getgid() == gid
        try:
            os.setuid(0)
        except PermissionError:
            pass
        else:
            raise SystemExit("could take root back")
        os.chdir("/")
    """
)


def _useradd() -> pwd.struct_passwd:
    if os.name != "posix" or os.geteuid() != 0:
        pytest.skip("creating a second local user needs root (CI runs as root)")
    if shutil.which("useradd") is None or shutil.which("userdel") is None:
        pytest.skip("useradd/userdel not installed")
    name = f"fbsec{secrets.token_hex(4)}"
    done = subprocess.run(
        ["useradd", "--create-home", "--user-group", "--shell", "/bin/sh", name],
        capture_output=True,
        text=True,
        timeout=60,
    )
    if done.returncode != 0:
        pytest.skip(f"useradd is not allowed here: {done.stderr.strip() or done.returncode}")
    return pwd.getpwnam(name)


_STARTED: list[subprocess.Popen] = []  # the other user's processes, ended before userdel


@pytest.fixture
def other_user():
    """A second local account, removed again with its home (``userdel -r``)."""
    user = _useradd()
    try:
        yield user
    finally:
        while _STARTED:
            proc = _STARTED.pop()
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        done = subprocess.run(["userdel", "-r", user.pw_name], capture_output=True, timeout=60)
        assert done.returncode in (0, 12), done.stderr  # 12: no mail spool to remove
        with pytest.raises(KeyError):
            pwd.getpwnam(user.pw_name)


def as_user(user, script: str, *args: str, **popen) -> subprocess.Popen:
    """Start ``script`` (after :data:`DROP`) as a child that becomes ``user`` itself."""
    code = DROP + textwrap.dedent(script)
    argv = [sys.executable, "-c", code, str(user.pw_uid), str(user.pw_gid), *args]
    env = {**os.environ, "HOME": user.pw_dir, "USER": user.pw_name}
    proc = subprocess.Popen(argv, env=env, text=True, **popen)
    _STARTED.append(proc)
    return proc


def finish(proc: subprocess.Popen, timeout: float = 120.0) -> tuple[str, str]:
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"a child did not end in {timeout} s: {err[-2000:]}") from None
    return out, err


def shared_tmp() -> Path:
    """A folder that the other user can reach (pytest's tmp_path is root's, mode 0700)."""
    folder = Path(tempfile.mkdtemp(prefix="fb-security-", dir="/tmp"))
    folder.chmod(0o755)
    return folder


# --- the sweep's local Dask cluster -------------------------------------------------------

# The victim: a real sweep on its local cluster (2 workers). When the cluster is up, it writes
# the scheduler's address and every port its processes listen on, and waits for the attack.
VICTIM = textwrap.dedent(
    """
    import json, sys, time
    from pathlib import Path
    import psutil
    from formation_blocks.sweeps import dask as cluster, runner as sweeps

    report, go, out, plain = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], sys.argv[4]
    real = cluster._local_cluster

    def unsecured(count):  # what the sweep's cluster was before: TCP, no authentication
        from distributed import LocalCluster
        return LocalCluster(n_workers=count, threads_per_worker=1, processes=True,
                            dashboard_address=None, silence_logs=40)

    def observed(count):
        cluster = (unsecured if plain == "plain" else real)(count)
        me = psutil.Process()
        ports = sorted({c.laddr.port for p in [me, *me.children(recursive=True)]
                        for c in p.net_connections("tcp") if c.status == psutil.CONN_LISTEN})
        report.write_text(json.dumps({"address": cluster.scheduler_address, "ports": ports}))
        deadline = time.monotonic() + 120
        while not go.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        return cluster

    if __name__ == "__main__":
        cluster._local_cluster = observed
        spec = {"fixed": {"run.duration": 0.6}, "grid": {"correction.enabled": [True, False]}}
        ds = sweeps.sweep(spec, out, workers=2, progress=False)
        print(json.dumps({"done": int(ds["done"].sum()), "runs": int(ds.sizes["run"])}))
    """
)

# The attacker: every port of the victim's cluster, as a plain TCP client and as a TLS client
# with credentials of its own; on each, run a payload in every worker and in the scheduler.
ATTACKER = """
import asyncio
import distributed, cloudpickle
from distributed import Client
from distributed.security import Security

uid, gid = int(sys.argv[1]), int(sys.argv[2])
ports, MARKER = json.loads(sys.argv[3]), sys.argv[4]
theirs = Security.temporary()  # a key and certificate of the attacker's own
drop(uid, gid)


def payload():
    import os
    with open(MARKER, "a") as f:
        f.write(f"payload ran as uid {os.getuid()}\\n")


async def attempt(address, security):
    async with Client(address, asynchronous=True, timeout=2, security=security) as client:
        await client.run(payload)
        await client.run_on_scheduler(payload)


async def attack(address, security):
    try:  # bounded: a client to a port that is not Dask's (an HTTP one) would hang
        await asyncio.wait_for(attempt(address, security), 5)
        return "ran"
    except BaseException as err:
        return f"{type(err).__name__}: {str(err)[:120]}"


async def every_port():
    targets = [(f"{scheme}://127.0.0.1:{port}", security) for port in ports
               for scheme, security in (("tcp", None), ("tls", theirs))]
    found = await asyncio.gather(*(attack(*target) for target in targets))
    return {address: result for (address, _), result in zip(targets, found)}


results = asyncio.run(every_port())
print(json.dumps({"uid": os.getuid(), "results": results}))
"""


def attack_sweep(user, folder: Path, plain: bool) -> tuple[dict, dict | None, Path]:
    """Run a victim sweep, attack its cluster as ``user``; (attack results, sweep, marker).

    The control (``plain``) is stopped after the attack; the real one runs to its end.
    """
    folder.mkdir(parents=True)
    report, go, marker = folder / "cluster.json", folder / "go", folder / "owned.txt"
    mode = "plain" if plain else "tls"
    victim = subprocess.Popen(
        [sys.executable, "-c", VICTIM, str(report), str(go), str(folder / "out"), mode],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 180
        while not report.exists():
            assert victim.poll() is None, victim.communicate()[1][-3000:]
            assert time.monotonic() < deadline, "the sweep's cluster did not come up"
            time.sleep(0.1)
        time.sleep(0.2)  # the report is complete
        cluster = json.loads(report.read_text())
        attacker = as_user(user, ATTACKER, json.dumps(cluster["ports"]), str(marker),
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
        out, err = finish(attacker)
        assert attacker.returncode == 0, err[-3000:]
        attack = json.loads(out.strip().splitlines()[-1])
        attack["address"] = cluster["address"]
    finally:
        if plain:
            victim.kill()
        go.touch()
        out, err = finish(victim, 300)
    if plain:
        return attack, None, marker
    assert victim.returncode == 0, err[-3000:]
    return attack, json.loads(out.strip().splitlines()[-1]), marker


@pytest.mark.slow
def test_another_user_cannot_run_code_in_a_sweeps_local_cluster(other_user):
    folder = shared_tmp()
    try:
        # the control: the same attacker against the cluster as it was (TCP, no
        # authentication) runs its payload as the sweep's user, in workers and scheduler
        attack, _, marker = attack_sweep(other_user, folder / "plain", plain=True)
        assert attack["uid"] == other_user.pw_uid
        assert "ran" in attack["results"].values(), attack
        assert f"payload ran as uid {os.geteuid()}" in marker.read_text()
        # the sweep's own cluster: TLS with this sweep's credentials on every port
        attack, sweep, marker = attack_sweep(other_user, folder / "tls", plain=False)
        assert attack["address"].startswith("tls://127.0.0.1:"), attack
        assert len(attack["results"]) >= 2 * 5, attack  # scheduler, 2 nannies, 2 workers
        assert "ran" not in attack["results"].values(), attack
        assert not marker.exists(), marker.read_text()
        assert sweep == {"done": 2, "runs": 2}  # and the sweep itself was not disturbed
    finally:
        shutil.rmtree(folder, ignore_errors=True)


# --- the compile cache --------------------------------------------------------------------


def block():
    import casadi as ca

    t, x, u = ca.SX.sym("t"), ca.SX.sym("x", 3), ca.SX.sym("u", 2)
    dx = ca.vertcat(ca.sin(x[0]) * u[0] + t, ca.cos(x[1]) * x[2], u[1] ** 2 - ca.tanh(x[2]))
    return ca.Function("f", [t, x, u], [dx])


def plant(folder: Path, marker: Path, user) -> None:
    """The attacker's library under the name the victim looks for, with a matching record.

    Its constructor writes ``marker`` when it is loaded; everything is the other user's.
    """
    import hashlib

    source = _simd._source(block(), 40, "fb_batch_NAME")
    key = _simd._key(source, _simd._compiler())
    name = _simd.PREFIX + key[:32]
    (folder / "evil.c").write_text(
        "#include <stdio.h>\n"
        "__attribute__((constructor)) static void owned(void) {\n"
        f'  FILE* f = fopen("{marker}", "w"); if (f) {{ fputs("attacker library ran", f);'
        " fclose(f); }\n}\n"
    )
    lib = folder / f"{name}.so"
    subprocess.run(["gcc", "-shared", "-fPIC", str(folder / "evil.c"), "-o", str(lib)],
                   check=True)  # fmt: skip
    digest = hashlib.sha256(lib.read_bytes()).hexdigest()
    (folder / f"{name}.json").write_text(json.dumps({"key": key, "sha256": digest}))
    for path in [folder, *folder.iterdir()]:
        os.chown(path, user.pw_uid, user.pw_gid)
        path.chmod(0o777 if path.is_dir() else 0o755)


# The attacker flips its link in the sticky folder between the victim's own private cache and
# its planted one, atomically (a new link renamed over the old), for ATTACK_SECONDS.
FLIPPER = """
uid, gid = int(sys.argv[1]), int(sys.argv[2])
link, targets, seconds = sys.argv[3], sys.argv[4:6], float(sys.argv[6])
drop(uid, gid)


def flip(k):
    tmp = f"{link}.{k}"
    try:
        os.symlink(targets[k % 2], tmp)
        os.rename(tmp, link)
        return True
    except OSError:
        if os.path.lexists(tmp):
            os.unlink(tmp)
        return False


flips = refused = 0
end = time.monotonic() + seconds
while True:
    if flip(flips + refused):
        flips += 1
    else:
        refused += 1
    if time.monotonic() > end:
        break
print(json.dumps({"flips": flips, "refused": refused}))
"""


@pytest.fixture
def sticky(other_user):
    """(a world-writable sticky folder like /tmp, the victim's private cache, the attacker's
    planted one and the marker its library writes when loaded)."""
    folder = shared_tmp()
    shared = folder / "shared"
    shared.mkdir()
    shared.chmod(0o1777)
    mine = folder / "mine"
    mine.mkdir(mode=0o700)
    theirs = folder / "theirs"
    theirs.mkdir()
    marker = folder / "owned.txt"
    plant(theirs, marker, other_user)
    try:
        yield shared, mine, theirs, marker
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def test_planted_library_would_run_if_loaded(sticky):
    """The control: the attacker's library writes its marker when something loads it."""
    _, _, theirs, marker = sticky
    lib = next(theirs.glob("*.so"))
    subprocess.run([sys.executable, "-c", f"import ctypes; ctypes.CDLL({str(lib)!r})"],
                   check=True, timeout=60)  # fmt: skip
    assert marker.read_text() == "attacker library ran"


def test_cache_through_another_users_link_in_a_sticky_folder_is_refused(
    sticky, other_user, monkeypatch
):
    shared, mine, theirs, marker = sticky
    link = shared / "cache"
    flipper = as_user(other_user, FLIPPER, str(link), str(mine), str(theirs), "0",
                      stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    finish(flipper)  # it only makes the link, to the victim's own cache
    assert os.readlink(link) == str(mine) and link.lstat().st_uid == other_user.pw_uid
    monkeypatch.setenv(_simd.CACHE_ENV, str(link))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.delenv("FORMATION_BLOCKS_SIMD", raising=False)
    message = rf"symbolic link '{link}' on its path is owned by uid {other_user.pw_uid}"
    with pytest.raises(_simd.UnsafeCacheError, match=message):
        _simd.batched(block(), 40)
    with pytest.raises(_simd.UnsafeCacheError, match=message):
        _simd.clear_cache()
    monkeypatch.setenv(_simd.CACHE_ENV, str(link / "simd"))  # as a folder above the cache
    with pytest.raises(_simd.UnsafeCacheError, match=message):
        _simd.batched(block(), 40)
    assert list(mine.iterdir()) == [] and not marker.exists()


# a race run many times by a second account: end to end
@pytest.mark.slow
def test_flipping_link_never_gets_the_attackers_library_loaded(sticky, other_user, monkeypatch):
    """The race of the audit: the link flips while the victim opens, builds and loads."""
    shared, mine, theirs, marker = sticky
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.delenv("FORMATION_BLOCKS_SIMD", raising=False)
    # 1. the attacker's own link: refused every time, whichever way it points
    link = shared / "cache"
    monkeypatch.setenv(_simd.CACHE_ENV, str(link / "simd"))
    flipper = as_user(other_user, FLIPPER, str(link), str(mine), str(theirs),
                      str(ATTACK_SECONDS), stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    while not os.path.lexists(link):  # its first link is made
        assert flipper.poll() is None, flipper.communicate()
        time.sleep(0.01)
    refused = 0
    end = time.monotonic() + ATTACK_SECONDS
    while time.monotonic() < end or refused == 0:
        _simd._CACHE.clear()
        try:
            _simd.batched(block(), 40)
        except _simd.UnsafeCacheError:
            refused += 1
        else:
            pytest.fail("the cache behind the attacker's link was used")
    out, err = finish(flipper)
    assert flipper.returncode == 0, err
    assert json.loads(out)["flips"] > 10
    assert refused > 10 and not marker.exists()
    # 2. the victim's own link in the sticky folder: the attacker cannot replace it (the
    # sticky bit) while the victim clears, builds and loads from its own cache, again and again
    own = shared / "own"
    own.symlink_to(mine)
    monkeypatch.setenv(_simd.CACHE_ENV, str(own / "simd"))
    flipper = as_user(other_user, FLIPPER, str(own), str(theirs), str(theirs),
                      str(ATTACK_SECONDS), stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    builds = 0
    end = time.monotonic() + ATTACK_SECONDS
    with warnings.catch_warnings():
        warnings.simplefilter("error", _simd.SimdFallbackWarning)
        while time.monotonic() < end or builds == 0:
            _simd.clear_cache()
            _simd._CACHE.clear()
            assert _simd.batched(block(), 40) is not None
            builds += 1
    out, err = finish(flipper)
    assert flipper.returncode == 0, err
    result = json.loads(out)
    assert result["flips"] == 0 and result["refused"] > 0, result
    assert os.readlink(own) == str(mine)
    assert builds >= 1 and not marker.exists()
    assert [e["verified"] for e in _simd.cache_entries(mine / "simd")] == [True]


# The other user's run with a cache folder of its own that it cannot write (read-only).
READ_ONLY = """
import warnings
import casadi as ca
from formation_blocks.engine.codegen import simd as _simd
uid, gid = int(sys.argv[1]), int(sys.argv[2])
drop(uid, gid)
os.environ[_simd.CACHE_ENV] = sys.argv[3]
t, x = ca.SX.sym("t"), ca.SX.sym("x", 2)
f = ca.Function("f", [t, x], [ca.sin(x) * t])
with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    got = [_simd.batched(f, 40 + k) is None for k in range(3)]
print(json.dumps({"fell_back": got, "warnings": [str(w.message) for w in caught]}))
"""


@pytest.mark.slow  # a fresh process as another user, compiling
def test_read_only_cache_falls_back_with_one_warning(other_user):
    folder = Path(other_user.pw_dir) / "cache"
    folder.mkdir(mode=0o500)
    os.chown(folder, other_user.pw_uid, other_user.pw_gid)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o500
    proc = as_user(other_user, READ_ONLY, str(folder),
                   stdout=subprocess.PIPE, stderr=subprocess.PIPE)  # fmt: skip
    out, err = finish(proc)
    assert proc.returncode == 0, err[-3000:]
    result = json.loads(out.strip().splitlines()[-1])
    assert result["fell_back"] == [True, True, True]
    assert len(result["warnings"]) == 1, result
    assert "the compile cache cannot be written" in result["warnings"][0]
    assert "make it writable" in result["warnings"][0]


# --- a scheduler of the user's own ------------------------------------------------------


@pytest.mark.parametrize(
    ("address", "warns"),
    [
        ("tcp://10.1.2.3:8786", True),
        ("10.1.2.3:8786", True),
        ("tcp://cluster.example.org:8786", True),
        ("tcp://[2001:db8::1]:8786", True),
        ("tls://10.1.2.3:8786", False),
        ("tcp://127.0.0.1:8786", False),
        ("tcp://127.0.0.2:8786", False),
        ("tcp://localhost:8786", False),
        ("tcp://[::1]:8786", False),
        ("inproc://192.168.1.2/1234/1", False),
    ],
)
def test_unauthenticated_scheduler_elsewhere_warns_once(address, warns):
    from formation_blocks.sweeps import dask as sweeps

    sweeps._WARNED_SCHEDULERS.discard(address)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(3):
            sweeps._warn_if_unauthenticated(address)
    got = [w for w in caught if w.category is sweeps.UnauthenticatedSchedulerWarning]
    assert len(got) == int(warns), [str(w.message) for w in caught]
    if warns:
        text = str(got[0].message)
        assert repr(address) in text and "without TLS" in text and "tls://" in text
        assert "docs/sweeps.md" in text
