"""Attacks by a second local user on a sweep's Dask cluster.

Each test creates a real second account (``useradd``; skipped with the reason where that
is not allowed) and runs the attacker as a real process of that account: a child of this
interpreter that imports what it needs and then drops to the other user's uid and gid for
good (the interpreter itself lives under a folder the other user cannot read). Nothing
is mocked: the victim is a real sweep with its real local cluster. The account is removed
(``userdel -r``) at the end.
"""

from __future__ import annotations

import json
import os
import pwd
import secrets
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
import warnings
from pathlib import Path

import pytest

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
    from formation_blocks.sweeps import runner as sweeps

    report, go, out, plain = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], sys.argv[4]
    real = sweeps._local_cluster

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
        sweeps._local_cluster = observed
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
    async with Client(address, asynchronous=True, timeout=3, security=security) as client:
        await client.run(payload)
        await client.run_on_scheduler(payload)


async def attack(address, security):
    try:  # bounded: a client to a port that is not Dask's (an HTTP one) would hang
        await asyncio.wait_for(attempt(address, security), 8)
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


def attack_sweep(user, folder: Path, plain: bool) -> tuple[dict, dict, Path]:
    """Run a victim sweep, attack its cluster as ``user``; (attack results, sweep, marker)."""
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
        go.touch()
        out, err = finish(victim, 300)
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
    from formation_blocks.sweeps import runner as sweeps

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
