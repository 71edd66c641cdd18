"""``--scheduler`` addresses, checked like any input before Dask sees them.

An address is ``scheme://host:port`` (``tcp``, ``tls``, ``ws``, ``wss``, ``ucx``)
or ``host:port`` (TCP). It is parsed here, and the host is reached with a plain
connection within :data:`CONNECT_TIMEOUT` seconds before anything is created, so
a typo, an unreachable host or a port where no Dask scheduler listens fails in
one line and leaves no store behind.
"""

from __future__ import annotations

import ipaddress
import select
import socket
import time

__all__ = ["CONNECT_TIMEOUT", "SchedulerAddressError", "check_scheduler_address"]

CONNECT_TIMEOUT = 10.0
"""Seconds to reach a scheduler (and, over TCP, to hear it answer as Dask does)."""

SCHEMES = ("tcp", "tls", "ws", "wss", "ucx")
"""Dask's network transports a sweep can use."""

_FORM = "give scheme://host:port, e.g. tls://10.0.0.5:8786 (or host:port for TCP)"


class SchedulerAddressError(ValueError):
    """A ``--scheduler`` address that is malformed or reaches no Dask scheduler."""


def _parse(address: str) -> tuple[str, str, int]:
    if not isinstance(address, str):
        raise SchedulerAddressError(f"--scheduler must be a string address; {_FORM}")
    text = address.strip()
    if not text:
        raise SchedulerAddressError(f"--scheduler is empty: {_FORM}")
    scheme, sep, rest = text.partition("://")
    if not sep:
        scheme, rest = "tcp", text
    if scheme not in SCHEMES:
        raise SchedulerAddressError(
            f"--scheduler {address!r}: {scheme!r} is not a Dask transport "
            f"(one of {', '.join(SCHEMES)}); {_FORM}"
        )
    if rest.startswith("["):  # [IPv6]:port
        host, bracket, tail = rest[1:].partition("]")
        if not bracket or not tail.startswith(":"):
            raise SchedulerAddressError(f"--scheduler {address!r}: no port after [host]; {_FORM}")
        port_text = tail[1:]
    else:
        host, colon, port_text = rest.rpartition(":")
        if not colon:
            raise SchedulerAddressError(f"--scheduler {address!r} has no port; {_FORM}")
    if not host or "/" in host or " " in host:
        raise SchedulerAddressError(f"--scheduler {address!r}: no host name; {_FORM}")
    port_text = port_text.rstrip("/")
    if not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise SchedulerAddressError(
            f"--scheduler {address!r}: port {port_text!r} is not a number from 1 to 65535"
        )
    return scheme, host, int(port_text)


def _answers_as_dask(sock: socket.socket, deadline: float) -> bool:
    """A Dask scheduler writes its handshake as soon as a TCP connection is made."""
    wait = max(0.0, deadline - time.monotonic())
    readable, _, _ = select.select([sock], [], [], wait)
    if not readable:
        return False
    try:
        return len(sock.recv(8)) > 0
    except OSError:
        return False


def check_scheduler_address(address, timeout: float = CONNECT_TIMEOUT) -> str:
    """The address, checked: well formed, reachable, and over TCP a Dask scheduler.

    Parameters
    ----------
    address : str
        ``scheme://host:port`` or ``host:port``.
    timeout : float
        Seconds to reach it (:data:`CONNECT_TIMEOUT`).

    Returns
    -------
    str
        The address as given (stripped).

    Raises
    ------
    SchedulerAddressError
        Naming the address and what is wrong with it.
    """
    scheme, host, port = _parse(address)
    text = address.strip()
    if scheme == "ucx":
        return text  # its own transport: Dask's Client reports its errors
    deadline = time.monotonic() + timeout
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as err:
        raise SchedulerAddressError(
            f"--scheduler {text!r}: the host {host!r} is unknown ({err.strerror})"
        ) from None
    last = None
    for family, kind, proto, _, where in infos:
        sock = socket.socket(family, kind, proto)
        sock.settimeout(max(0.1, deadline - time.monotonic()))
        try:
            sock.connect(where)
        except OSError as err:
            last = err
            sock.close()
            continue
        try:
            if scheme == "tcp" and not _answers_as_dask(sock, deadline):
                raise SchedulerAddressError(
                    f"--scheduler {text!r}: something listens there but does not answer as a "
                    f"Dask scheduler within {timeout:g} s (is it a web page or another service? "
                    "the scheduler's own port is usually 8786)"
                )
        finally:
            sock.close()
        return text
    what = "no answer" if isinstance(last, TimeoutError | socket.timeout) else last
    kind = "loopback " if _is_loopback(host) else ""
    raise SchedulerAddressError(
        f"--scheduler {text!r}: cannot reach the {kind}host within {timeout:g} s ({what}); "
        "is the scheduler running (dask scheduler --port ...) and the address right?"
    )


def _is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"
