"""Where a sweep's chunks run: in this process, on a local Dask cluster that only this
process can reach, or on a scheduler given by address."""

from __future__ import annotations

import itertools
import os
import warnings
from collections.abc import Callable
from typing import Any

from formation_blocks.sweeps.errors import SweepError, UnauthenticatedSchedulerWarning
from formation_blocks.sweeps.store import _Store
from formation_blocks.sweeps.worker import run_chunk

__all__ = ["DASK_CONFIG", "SMALL_SWEEP"]

SMALL_SWEEP = 40
"""Sweeps of at most this many runs (and no scheduler) run in this process."""


def _machine_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


_DASK_TRIM = "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_"
"""Dask starts its workers with ``MALLOC_TRIM_THRESHOLD_=65536`` (to hand freed memory
back to the system at once). That also fixes glibc's mmap threshold at 128 KiB, so
every array of a batch is mapped fresh and faulted in page by page: 3.1 times the page
faults and 4 ms more CPU a run (27.8 against 23.6 ms, the thesis sweep's chunks in one
process with and without it). The local cluster's workers keep glibc's own adaptive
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
    runs = sum(b - a for a, b in todo)
    where = scheduler
    if scheduler is not None and not isinstance(scheduler, str):
        where = scheduler.scheduler_address  # a cluster object
    info: dict[str, Any] = {"scheduler": where or "local", "chunks": len(todo)}
    if scheduler is None and (workers == 1 or (workers is None and runs <= SMALL_SWEEP)):
        info["mode"] = "in-process"
        for a, b in todo:
            on_result(run_chunk(store.task(a, b)))
        return info
    import dask
    import distributed  # noqa: F401 - its defaults first: set() restores only what it saw

    with dask.config.set(DASK_CONFIG):  # the workers of a local cluster get it too
        return _execute_dask(store, todo, scheduler, workers, on_result, info)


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
            silence_logs=40,
        )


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


def _execute_dask(store, todo, scheduler, workers, on_result, info) -> dict:
    from distributed import Client, as_completed

    cluster = None
    if scheduler is None:
        count = max(1, min(workers or _machine_workers(), len(todo)))
        from distributed.deploy.spec import SpecCluster

        before = set(SpecCluster._instances)
        try:
            cluster = _local_cluster(count)
            client = Client(cluster)
        except BaseException:  # interrupted while the cluster starts: what started, stops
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
        _close(client, cluster, CLOSE_TIMEOUT_ABORT)
        raise
    _close(client, cluster, None)
    return info


CLOSE_TIMEOUT_ABORT = 1.0
"""Seconds the client and the local cluster get to close when a sweep is interrupted or
fails (its finished chunks are in the store already); after a normal end they close
without a limit."""


def _abandon(cluster) -> None:
    """Close a local cluster within :data:`CLOSE_TIMEOUT_ABORT`, or leave it to end with this
    process: Dask's exit hook would wait 10 s more for it and print its traceback, and its
    worker processes are daemons, which end with this process anyway."""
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
