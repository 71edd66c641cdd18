"""``--scheduler`` is checked like input: one line, a stated time-out, nothing left behind.

Every address used here is on this machine (127.0.0.1): a closed port, a web
server, a real Dask scheduler.
"""

from __future__ import annotations

import http.server
import socket
import threading
import time

import pytest

from formation_blocks.sweeps import SweepError, sweep
from formation_blocks.sweeps.addresses import (
    SchedulerAddressError,
    check_scheduler_address,
)

SPEC = {"base": {"run": {"duration": 0.5}}, "grid": {"gains.k1x": [1.0, 1.2]}}


@pytest.mark.parametrize(
    ("address", "says"),
    [
        ("", "empty"),
        ("   ", "empty"),
        ("scheduler", "no port"),
        ("http://127.0.0.1:8786", "not a Dask transport"),
        ("tcp://127.0.0.1:port", "not a number"),
        ("tcp://127.0.0.1:0", "not a number from 1"),
        ("tcp://127.0.0.1:70000", "not a number from 1"),
        ("tcp://:8786", "no host"),
        ("tcp://[::1]8786", "no port"),
        ("tcp://no-such-host.invalid:8786", "unknown"),
    ],
)
def test_a_malformed_address_is_one_line_naming_it(address, says):
    with pytest.raises(SchedulerAddressError, match=says) as err:
        check_scheduler_address(address, timeout=2.0)
    assert "\n" not in str(err.value)


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_closed_port_fails_at_once_and_leaves_no_store(tmp_path):
    address = f"tcp://127.0.0.1:{_closed_port()}"
    start = time.monotonic()
    with pytest.raises(SweepError, match="cannot reach"):
        sweep(SPEC, tmp_path / "out", scheduler=address, progress=False)
    assert time.monotonic() - start < 30  # far inside the stated time-out, not a hang
    assert not (tmp_path / "out" / "results.zarr").exists()


def test_a_web_server_is_not_taken_for_a_scheduler(tmp_path, monkeypatch):
    from formation_blocks.sweeps import runner

    # a web server never speaks first: the check waits out its time-out (10 s by default)
    monkeypatch.setattr(
        runner, "check_scheduler_address", lambda a: check_scheduler_address(a, timeout=1.0)
    )
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), http.server.BaseHTTPRequestHandler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    try:
        address = f"tcp://127.0.0.1:{server.server_address[1]}"
        with pytest.raises(SweepError, match="does not answer as a Dask scheduler"):
            sweep(SPEC, tmp_path / "out", scheduler=address, progress=False)
    finally:
        server.shutdown()
        server.server_close()
    assert not (tmp_path / "out" / "results.zarr").exists()


@pytest.mark.slow
def test_a_real_scheduler_passes_the_check(tmp_path):
    from formation_blocks.analysis.sweep import dask_processes

    with dask_processes(workers=1, folder=tmp_path) as (address, _):
        assert check_scheduler_address(address) == address
