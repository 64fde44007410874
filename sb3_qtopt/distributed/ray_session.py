"""Joining Ray: an embedded local instance by default, an existing cluster when given its address."""

import math
import os
import socket
from typing import Any

import ray

# Ray's own (mixed-case) name of the raylet setting; the raylet reads it from its environment when it starts.
WORKER_NICENESS = "RAY_worker_niceness"


def _gcs_host_port(ray_address: str) -> tuple[str, int] | None:
    """
    :param ray_address: ``"auto"``, ``"host:port"`` or ``"ray://host:port"``.
    :return: The host and port that joining connects to first, ``None`` when it cannot be told (then Ray decides).
    """
    address = ray_address.strip()
    if address.startswith("ray://"):
        address = address[len("ray://") :]
    elif address == "auto":
        try:  # the address of ``RAY_ADDRESS`` or of the cluster last started on this machine
            from ray._private.services import canonicalize_bootstrap_address

            address = canonicalize_bootstrap_address("auto") or ""
        except Exception:  # no cluster recorded, or Ray moved the helper: Ray's own error follows
            return None
    host, _, port = address.rpartition(":")
    host = host.strip("[]")  # "[::1]:6379"
    if not host or not port.isdigit():
        return None
    return host, int(port)


def check_reachable(ray_address: str, timeout_s: float) -> None:
    """
    Fail fast when nothing listens at the address of a Ray cluster.

    ``ray.init(address=...)`` retries an address that does not answer without any time limit; a plain TCP connection
    to the head's port tells within ``timeout_s`` whether there is something to join.

    :param ray_address: Address of a cluster (``"auto"``, ``"host:port"``, ``"ray://host:port"``).
    :param timeout_s: Longest wait for the connection, in seconds.
    :raises ConnectionError: Nothing accepted a connection at that address within ``timeout_s``.
    """
    host_port = _gcs_host_port(ray_address)
    if host_port is None:
        return
    try:
        with socket.create_connection(host_port, timeout=timeout_s):
            pass
    except OSError as exc:
        raise ConnectionError(
            f"cannot reach a Ray cluster at ray_address={ray_address!r} ({host_port[0]}:{host_port[1]}: {exc or 'timed out'}, "
            f"waited up to ray_connect_timeout_s={timeout_s:g} s). Start one with `ray start --head` on the head node "
            "and pass the address it prints, or pass ray_address=None to run a local Ray inside this process."
        ) from exc


def connect(
    ray_address: str | None,
    num_cpus_needed: float,
    num_cpus: int | None,
    init_kwargs: dict[str, Any],
    connect_timeout_s: float = 30.0,
) -> bool:
    """
    Make sure this process is connected to Ray.

    An already initialised Ray (the caller's) is used as it is. Otherwise ``ray_address=None`` starts a local Ray
    inside this process with ``num_cpus`` logical CPUs (by default what the actors reserve, so that they all fit
    even on a machine with fewer cores), and ``"auto"``, ``"ip:port"`` or ``"ray://host:port"`` joins a cluster, after
    checking within ``connect_timeout_s`` that something listens there (Ray itself would wait forever).
    The embedded Ray runs its workers at the learner's priority (``RAY_worker_niceness=0`` unless the environment
    sets it): Ray's default of 15 treats workers as background work, but here the collectors and updaters are the
    training, and on a machine with other jobs they would starve while the learner waits for them.

    :param ray_address: Address of a cluster, or ``None``.
    :param num_cpus_needed: CPUs the actors reserve.
    :param num_cpus: CPUs of an embedded Ray (``None``: ``num_cpus_needed``, at least 1).
    :param init_kwargs: Extra keyword arguments of ``ray.init``.
    :param connect_timeout_s: Longest wait for the cluster at ``ray_address`` to answer, in seconds.
    :return: Whether this call initialised Ray (then the caller must ``ray.shutdown()``).
    """
    if ray.is_initialized():
        return False
    kwargs: dict[str, Any] = {"include_dashboard": False, **init_kwargs}
    if ray_address is not None:
        kwargs.pop("include_dashboard")  # a cluster's head decides about its dashboard
        check_reachable(ray_address, connect_timeout_s)
        ray.init(address=ray_address, **kwargs)
        return True
    kwargs.setdefault("num_cpus", num_cpus or max(1, math.ceil(num_cpus_needed)))
    set_here = WORKER_NICENESS not in os.environ
    if set_here:
        os.environ[WORKER_NICENESS] = "0"  # the raylet inherits this process's environment
    try:
        ray.init(**kwargs)
    finally:
        if set_here:
            del os.environ[WORKER_NICENESS]
    return True
