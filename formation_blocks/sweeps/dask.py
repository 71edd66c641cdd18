"""Where a sweep's chunks run: in this process, on a local Dask cluster that only this
process can reach, or on a scheduler given by address."""

from __future__ import annotations

import contextlib
import itertools
import logging
import os
import warnings
from collections.abc import Callable
from typing import Any

from formation_blocks.sweeps.errors import SweepError, UnauthenticatedSchedulerWarning
from formation_blocks.sweeps.store import _Store
from formation_blocks.sweeps.worker import run_chunk

__all__ = ["DASK_CONFIG", "SMALL_SWEEP", "local_workers"]

SMALL_SWEEP = 40
"""Sweeps of at most this many runs (and no scheduler) run in this process."""


def _machine_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _load() -> float:
    """The machine's 1-minute load average (0 where the system does not report it)."""
    try:
        return max(0.0, os.getloadavg()[0])
    except (AttributeError, OSError):  # pragma: no cover - not POSIX
        return 0.0


def local_workers(runs: int, chunks: int, workers: int | None = None) -> int:
    """Worker processes for ``runs`` runs in ``chunks`` chunks on this machine (1: this process).

    ``workers`` given: that many, at most one per chunk. By default the processes
    must pay for themselves: a sweep of at most :data:`SMALL_SWEEP` runs runs in this
    process (a worker's start costs about as much CPU as a few runs), and a larger
    one gets one worker per *idle* core, the cores this process may use less the
    1-minute load average at the start, rounded (at least 1, at most one per chunk).
    On a machine whose cores are busy, a second process only competes with the first
    (and with the other users) and adds its start-up and the cluster's traffic, so the
    sweep then runs in this process.

    Parameters
    ----------
    runs : int
        Runs left to run.
    chunks : int
        Chunks they make (Dask tasks).
    workers : int, optional
        The number asked for (``--workers``).

    Returns
    -------
    int
        Worker processes; 1 means no cluster: the runs run in this process.
    """
    if workers is not None:
        return max(1, min(workers, chunks))
    if runs <= SMALL_SWEEP:
        return 1
    idle = round(_machine_workers() - _load())
    return max(1, min(idle, _machine_workers(), chunks))


_DASK_TRIM = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"
"""Dask starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536`` (to hand freed memory
back to the system at once). That also fixes glibc's mmap threshold at 128 KiB, so
every array of a batch is mapped fresh and faulted in page by page: about three times
the page faults and a measurable share more CPU a run (docs/benchmarks.md). The local cluster's workers keep glibc's own adaptive
thresholds; a batch's arrays are bounded (:data:`MAX_CHUNK_VEHICLES`), and so is what a
worker keeps. Workers started by hand (``--scheduler``) keep their own setting."""


DASK_CONFIG = {
    "distributed.worker.profile.enabled": False,  # a stack sample every 10 ms per worker
    "distributed.admin.tick.interval": "1s",  # the event-loop health check, every 20 ms
    "distributed.admin.system-monitor.interval": "5s",
    "distributed.scheduler.work-stealing": False,  # few chunks in flight, queued centrally
    "distributed.scheduler.active-memory-manager.start": False,  # no replicas to manage
    "distributed.worker.memory.monitor-interval": "1s",  # was 100 ms; results stream out
    _DASK_TRIM: None,  # glibc's own malloc thresholds in the local workers (_DASK_TRIM)
    "distributed.worker.multiprocessing-method": "forkserver",  # imports once (_forkserver)
}
"""Dask settings of a sweep's client and local cluster: the defaults' periodic work
cost an idle two-worker cluster 4.7 % of a core in this process and 3.5 % in each
worker (1.1 % and 0.45 % with these), which a long sweep pays in full; and the local
workers start without Dask's malloc setting (:data:`_DASK_TRIM`)."""


def _execute(
    store: _Store,
    todo: list[tuple[int, int]],
    scheduler,
    workers: int | None,
    on_result: Callable[[dict], None],
) -> dict:
    """Run the chunks ``todo`` in this process or on Dask; call ``on_result`` as each ends."""
    start = _cpu_snapshot()
    runs = sum(b - a for a, b in todo)
    where = scheduler
    if scheduler is not None and not isinstance(scheduler, str):
        where = scheduler.scheduler_address  # a cluster object
    info: dict[str, Any] = {"scheduler": where or "local", "chunks": len(todo)}
    if scheduler is None:
        info["load_average"] = round(_load(), 2)  # what local_workers decided from
        workers = local_workers(runs, len(todo), workers)
    if scheduler is None and workers == 1:
        info["mode"] = "in-process"
        for a, b in todo:
            on_result(run_chunk(store.task(a, b)))
        _cpu_since(start, info)
        return info
    import dask
    import distributed  # noqa: F401 - its defaults first: set() restores only what it saw

    with dask.config.set(DASK_CONFIG):  # the workers of a local cluster get it too
        return _execute_dask(store, todo, scheduler, workers, on_result, info, start)


def _cpu_snapshot() -> dict[int, float]:
    """CPU seconds so far of this process and of every process under it, by process id."""
    import psutil  # a dependency of distributed

    me = psutil.Process()
    out = {}
    for proc in [me, *me.children(recursive=True)]:
        try:
            times = proc.cpu_times()
        except psutil.Error:  # ended meanwhile
            continue
        out[proc.pid] = times.user + times.system
    return out


def _cpu_since(start: dict[int, float], info: dict) -> None:
    """Put into ``info`` the CPU seconds that this process (``cpu_seconds_this_process``)
    and the processes under it (``cpu_seconds_child_processes``: the local cluster's fork
    server and workers, start-up and imports included) spent since ``start``
    (:func:`_cpu_snapshot`), and their sum, ``process_cpu_seconds``."""
    now = _cpu_snapshot()
    spent = {pid: max(0.0, cpu - start.get(pid, 0.0)) for pid, cpu in now.items()}
    own = spent.pop(os.getpid(), 0.0)
    children = sum(spent.values())
    info.update(
        cpu_seconds_this_process=own,
        cpu_seconds_child_processes=children,
        process_cpu_seconds=own + children,
    )


def _local_cluster(count: int):
    """A ``distributed.LocalCluster`` of ``count`` single-threaded worker processes that only
    this process can reach.

    Its scheduler, nannies and workers listen on 127.0.0.1 over TLS with a key and a
    self-signed certificate made for this cluster alone (``Security.temporary()``: held in
    memory, handed to the workers through the pipe that starts them), and each side asks
    the other for a certificate signed by that key: a client without it, another local
    user's, cannot connect, let alone run code in the workers. No dashboard, and the HTTP
    servers Dask starts anyway (on a free port of 127.0.0.1) serve no pages. Made inside
    ``dask.config.set(DASK_CONFIG)``: its workers are spawned with it."""
    import dask
    from distributed import LocalCluster
    from distributed.security import Security

    _forkserver()
    no_pages = {"distributed.scheduler.http.routes": [], "distributed.worker.http.routes": []}
    with dask.config.set(no_pages):
        return LocalCluster(
            n_workers=count,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            security=Security.temporary(),
            dashboard_address=None,
            scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
            silence_logs=logging.CRITICAL,  # a worker logs tracebacks while it stops
        )


WORKER_PRELOAD = ("distributed", "numpy", "formation_blocks.sweeps.worker")
"""What the fork server imports once, before it forks the local workers (:func:`_forkserver`)."""


def _forkserver() -> None:
    """Start multiprocessing's fork server for the local cluster's workers, once a process.

    A spawned worker is a fresh interpreter: it imports Dask and this library again
    (a few seconds of CPU each, before its first run). With
    ``multiprocessing-method = forkserver`` (:data:`DASK_CONFIG`) the fork server
    imports them once (:data:`WORKER_PRELOAD`) and every worker is a fork of it.

    The server is started with its standard error on ``os.devnull``, which its workers
    inherit: a Ctrl-C reaches the whole process group, and a worker (or the server)
    interrupted in the middle of its imports would print its traceback, while only
    this process has anything to say (it stops the cluster, in one line). What goes
    wrong in a run is recorded in the store (``error``), and a worker that dies is
    reported by the sweep. Nothing happens when the configuration names another
    method, or the server runs already.
    """
    import dask

    if dask.config.get("distributed.worker.multiprocessing-method") != "forkserver":
        return
    from multiprocessing import forkserver

    from distributed.utils import get_mp_context

    context = get_mp_context()  # Dask sets its own preload list once; then it is ours
    context.set_forkserver_preload(list(WORKER_PRELOAD))
    quiet = os.open(os.devnull, os.O_WRONLY)
    saved = os.dup(2)
    try:
        os.dup2(quiet, 2)  # the server's stderr: only while it is forked and executed
        forkserver.ensure_running()
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(quiet)


_WARNED_SCHEDULERS: set[str] = set()


def _warn_if_unauthenticated(address: str) -> None:
    """Warn once per address when a scheduler on another machine is reached without TLS."""
    import ipaddress
    from urllib.parse import urlsplit

    scheme = address.split("://", 1)[0] if "://" in address else "tcp"
    if scheme in ("tls", "inproc") or address in _WARNED_SCHEDULERS:
        return
    try:
        host = urlsplit(address if "://" in address else f"tcp://{address}").hostname or ""
    except ValueError:
        host = ""
    try:
        local = ipaddress.ip_address(host).is_loopback
    except ValueError:
        local = host == "localhost"
    if local:
        return
    _WARNED_SCHEDULERS.add(address)
    warnings.warn(
        f"the Dask scheduler {address!r} is reached without TLS: anyone who can reach its "
        "port can run code in its workers and read the runs; start it with TLS and "
        "connect to tls://... with a Security configuration (see 'Security' in docs/sweeps.md)",
        UnauthenticatedSchedulerWarning,
        stacklevel=2,
    )


def _check_tls_settings(address: str) -> None:
    """Refuse a ``tls://`` scheduler when Dask's configuration holds no client certificate."""
    if not address.startswith("tls://"):
        return
    from distributed.security import Security

    security = Security()  # from Dask's configuration, as Client(address) reads it
    if not (security.tls_ca_file and security.tls_client_cert):
        raise SweepError(
            f"scheduler {address!r} is TLS, but Dask's configuration names no CA file and "
            "client certificate: set distributed.comm.tls.ca-file and "
            "distributed.comm.tls.client.cert/key (see 'Security' in docs/sweeps.md)"
        )


def _execute_dask(store, todo, scheduler, workers, on_result, info, start) -> dict:
    from distributed import Client, as_completed

    cluster = None
    if scheduler is None:
        count = workers  # local_workers(): more than 1
        from distributed.deploy.spec import SpecCluster

        before = set(SpecCluster._instances)
        try:
            cluster = _local_cluster(count)
            client = Client(cluster)
        except BaseException:  # interrupted while the cluster starts: what started, stops
            _kill_new_processes(start)
            for made in set(SpecCluster._instances) - before:
                _abandon(made)
            raise
        info.update(mode="LocalCluster", workers=count)
    elif isinstance(scheduler, str):
        _warn_if_unauthenticated(scheduler)
        _check_tls_settings(scheduler)
        client = Client(scheduler, timeout=30)
        info.update(mode="scheduler", workers=len(client.scheduler_info()["workers"]))
    else:  # a cluster object (a study's shared local cluster): its own security
        client = Client(scheduler)
        info.update(mode="scheduler", workers=len(client.scheduler_info()["workers"]))
    try:
        in_flight = max(4, 3 * max(1, info["workers"]))
        pending = iter(todo)
        futures = as_completed()
        for a, b in itertools.islice(pending, in_flight):
            futures.add(client.submit(run_chunk, store.task(a, b), pure=False))
        for future in futures:
            result = future.result()
            future.release()
            on_result(result)
            nxt = next(pending, None)
            if nxt is not None:
                futures.add(client.submit(run_chunk, store.task(*nxt), pure=False))
    except BaseException:  # interrupted or failed: stop at once, the results are in the store
        if cluster is not None:
            _kill_new_processes(start)
        _close(client, cluster, CLOSE_TIMEOUT_ABORT)
        raise
    _cpu_since(start, info)  # before the workers end
    _close(client, cluster, None)
    return info


def _kill_new_processes(start: dict[int, float]) -> None:
    """SIGKILL the processes this sweep's local cluster started (those under this process
    that were not there at ``start``, :func:`_cpu_snapshot`): the fork server first, so
    that it forks no more, then its workers. A sweep that is stopped must not wait for a
    worker still starting (the server may be in the middle of its imports, a few seconds
    on a busy machine), and a killed worker prints nothing. The workers hold no results
    (the store is written here), and multiprocessing's resource tracker is spared (it
    removes the cluster's semaphores). Killed, they are not waited for: the server is
    reaped by multiprocessing when a sweep needs it again, and the workers by the
    system. Dask's own log (logger ``distributed``) says only what is critical from
    then on: the scheduler and nannies closing around the stopped workers would print
    a line each after the sweep's one."""
    import psutil

    logging.getLogger("asyncio").addFilter(_QUIET_ABORT)  # the nannies' start tasks fail now
    logging.getLogger("distributed").setLevel(logging.CRITICAL)  # their "closed" lines too
    try:
        found = psutil.Process().children(recursive=True)
    except psutil.Error:  # pragma: no cover - this process is always there
        return
    mine = []
    for proc in found:
        try:
            command = " ".join(proc.cmdline())
        except psutil.Error:  # ended meanwhile
            continue
        if proc.pid not in start and "resource_tracker" not in command:
            mine.append((0 if "forkserver" in command else 1, proc))
    for _, proc in sorted(mine, key=lambda item: item[0]):
        with contextlib.suppress(psutil.Error):
            proc.kill()


CLOSE_TIMEOUT_ABORT = 1.0
"""Seconds the client and the local cluster get to close when a sweep is interrupted or
fails (its finished chunks are in the store already); after a normal end they close
without a limit."""


class _StartFailures(logging.Filter):
    """Drops asyncio's "Task exception was never retrieved" for the start tasks of a
    cluster that was stopped while it started (a nanny whose worker never came up):
    the sweep was interrupted, and says so in one line."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        text = f"{record.msg} {exc!r}"
        return not ("never retrieved" in text and "failed to start" in text)


_QUIET_ABORT = _StartFailures()


def _abandon(cluster) -> None:
    """Close a local cluster within :data:`CLOSE_TIMEOUT_ABORT`, or leave it to end with this
    process: Dask's exit hook would wait 10 s more for it and print its traceback, and its
    worker processes are daemons, which end with this process anyway."""
    logging.getLogger("asyncio").addFilter(_QUIET_ABORT)  # once: a filter is kept only once
    try:
        cluster.close(timeout=CLOSE_TIMEOUT_ABORT)
    except Exception:  # noqa: BLE001 - closing what is already failing: the first error counts
        pass
    if str(getattr(cluster, "status", "")) != "Status.closed":
        cluster.shutdown_on_close = False


def _close(client, cluster, timeout: float | None) -> None:
    """Close the client, then the local cluster (if this sweep made one); with a
    ``timeout``, a sweep that is being stopped: nothing may hold it up."""
    if timeout is None:
        client.close()
        if cluster is not None:
            cluster.close()
        return
    try:
        client.close(timeout=timeout)
    except Exception:  # noqa: BLE001 - closing what is already failing: the first error counts
        pass
    if cluster is not None:
        _abandon(cluster)
