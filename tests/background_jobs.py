"""Test work that is mostly waiting on other processes, started when the session starts.

A test marked ``@pytest.mark.background(job=job)`` has its ``job(folder, run)`` started in a
background thread as soon as the session's tests are collected, and is itself moved to the
end of the session; its ``background`` fixture returns what the job returned (or raises
what it raised). The suite runs on one core; such jobs (a fresh virtual environment filled
by pip, notebooks executed in real kernels, ``formation-blocks`` commands and import probes
in fresh processes) then use the other one instead of adding their time to the session's.
A job must not touch what the tests in this process share (CasADi objects, the umask,
``os.environ``): it runs processes and reads and writes files in its own folder.

``job`` receives a fresh folder and ``run``, a :func:`subprocess.run` that is stopped with
the session; without ``env`` its process gets the environment the session started with,
not whatever a test running at that moment has monkeypatched. Jobs run one after another,
in the order of their tests; tests that mark the same job share its one run.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
import threading
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path


class BackgroundJobs:
    """The session's background jobs, keyed by the node id of the test that reads each."""

    def __init__(self) -> None:
        self._futures: dict[str, Future] = {}
        self._procs: set[subprocess.Popen] = set()
        self._lock = threading.Lock()
        self._stopping = threading.Event()
        self._executor: ThreadPoolExecutor | None = None
        self._folder: Path | None = None
        self.environ = dict(os.environ)  # the session's, before any test changes it

    def start(self, jobs: list[tuple[str, object]]) -> None:
        """Start ``(node id, job)`` pairs, in order, in one background thread."""
        if not jobs:
            return
        self._folder = Path(tempfile.mkdtemp(prefix="fb-background-"))
        self._executor = ThreadPoolExecutor(max_workers=1, thread_name_prefix="fb-background")
        started: dict[int, Future] = {}  # tests that mark the same job share one run of it
        for nodeid, job in jobs:
            if id(job) not in started:
                folder = self._folder / f"job{len(started)}"
                started[id(job)] = self._executor.submit(self._one, job, folder)
            self._futures[nodeid] = started[id(job)]

    def _one(self, job, folder: Path):
        if self._stopping.is_set():
            raise RuntimeError("the session ended before this background job started")
        folder.mkdir()
        return job(folder, self.run)

    def run(self, args, *, check=False, capture_output=False, text=None, timeout=None, **kwargs):
        """:func:`subprocess.run`, stopped (SIGKILL) when the session ends."""
        if capture_output:
            kwargs.update(stdout=subprocess.PIPE, stderr=subprocess.PIPE)
        kwargs.setdefault("env", self.environ)
        with self._lock:
            if self._stopping.is_set():
                raise RuntimeError("the session ended")
            proc = subprocess.Popen(args, text=text, **kwargs)
            self._procs.add(proc)
        try:
            try:
                out, err = proc.communicate(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
                raise
        finally:
            with self._lock:
                self._procs.discard(proc)
        done = subprocess.CompletedProcess(args, proc.returncode, out, err)
        if check:
            done.check_returncode()
        return done

    def result(self, nodeid: str):
        """What the job of test ``nodeid`` returned; raises what it raised."""
        return self._futures[nodeid].result()

    def stop(self) -> None:
        """Kill what still runs, wait for the thread, remove the jobs' folders."""
        self._stopping.set()
        with self._lock:
            for proc in self._procs:
                proc.kill()
        if self._executor is not None:
            self._executor.shutdown(wait=True, cancel_futures=True)
        if self._folder is not None:
            shutil.rmtree(self._folder, ignore_errors=True)
