"""One DDS domain per test module, so that test modules, and two pytest runs on this machine, never hear each other.

A test that talks DDS requests the module-scoped ``ros_domain`` fixture (conftest.py), which holds a
:class:`DomainLease` for the module: its contexts are initialised with ``rclpy.init(context=ctx,
domain_id=domain_id())``, its subprocesses get ``env=ros_env()``. While the lease is held, ``ROS_DOMAIN_ID`` in
``os.environ`` is the module's domain too (restored afterwards), for the project's own ``main()`` functions run in the
test's process, which call ``rclpy.init(args)`` and so read the environment.

The domain is derived from the module's name (:func:`preferred_domain`, one of :data:`DOMAINS`: within the 0-101
that ROS 2's "About Domain ID" calls safe on Linux (higher ones can meet the ephemeral ports), clear of scripts/env.sh's
default 42 and of the 60-89 that the benchmarks and people at the machine use by hand) and reserved with an exclusive ``flock`` on
``<tmp>/hexapod_ros_dds/<domain>.lock``: a domain that this run has used already, or that another process holds (a
concurrent suite), is skipped for the next free one. The lock goes with the process, however it ends.
"""
from __future__ import annotations

import fcntl
import os
import tempfile
import zlib
from pathlib import Path

#: the domains the tests lease: 1-101 but 42 and 60-89
DOMAINS = tuple(d for d in range(1, 102) if d != 42 and not 60 <= d <= 89)
LOCK_DIR = Path(tempfile.gettempdir()) / "hexapod_ros_dds"

_used: set = set()                             # every domain this process has leased (never handed out twice)
_current: "DomainLease | None" = None


def preferred_domain(name: str) -> int:
    """The domain a module named ``name`` gets when nothing else holds it: a stable hash into :data:`DOMAINS`."""
    return DOMAINS[zlib.crc32(name.encode()) % len(DOMAINS)]


def _try_lock(domain: int):
    """An open file descriptor holding the exclusive lock on ``domain``, or None if another process holds it."""
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    fd = os.open(LOCK_DIR / f"{domain}.lock", os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    os.ftruncate(fd, 0)
    os.write(fd, f"{os.getpid()}\n".encode())
    return fd


class DomainLease:
    """The DDS domains of one test module: ``ids[0]`` (``id``) and, on demand, further ones (``domain(k)``) for a
    test that must not meet what an earlier test of the module left on the wire. A context manager."""

    def __init__(self, name: str):
        self.name = name
        self.ids: list = []
        self._fds: list = []
        self._saved_env: dict = {}

    def _lease_one(self) -> int:
        start = DOMAINS.index(preferred_domain(self.name))
        for k in range(len(DOMAINS)):
            d = DOMAINS[(start + k) % len(DOMAINS)]
            if d in _used:
                continue
            fd = _try_lock(d)
            if fd is not None:
                _used.add(d)
                self.ids.append(d)
                self._fds.append(fd)
                return d
        raise RuntimeError(f"no free DDS domain among the {len(DOMAINS)} of DOMAINS for {self.name} "
                           f"(this run used {len(_used)}; see the locks in {LOCK_DIR})")

    @property
    def id(self) -> int:
        return self.ids[0]

    def domain(self, k: int = 0) -> int:
        while len(self.ids) <= k:
            self._lease_one()
        return self.ids[k]

    def env(self, k: int = 0, **extra) -> dict:
        """``os.environ`` with this module's k-th domain, localhost discovery and ``extra``: a subprocess's env."""
        return dict(os.environ, ROS_DOMAIN_ID=str(self.domain(k)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
                    **{key: str(v) for key, v in extra.items()})

    def __enter__(self):
        global _current
        if _current is not None:
            raise RuntimeError(f"a DDS domain lease for {_current.name} is still held")
        self._lease_one()
        for key, value in (("ROS_DOMAIN_ID", str(self.id)), ("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")):
            self._saved_env[key] = os.environ.get(key)
            os.environ[key] = value
        _current = self
        return self

    def __exit__(self, *exc):
        global _current
        _current = None
        for key, value in self._saved_env.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
        for fd in self._fds:
            os.close(fd)                       # releases the flock; the domain stays in _used for this run
        self._fds = []


def current() -> DomainLease:
    if _current is None:
        raise RuntimeError("no DDS domain is leased: the test must request the module-scoped `ros_domain` fixture "
                           "(conftest.py), e.g. @pytest.mark.usefixtures(\"ros_domain\")")
    return _current


def domain_id(k: int = 0) -> int:
    """The current test module's DDS domain (its k-th one): for ``rclpy.init(context=ctx, domain_id=domain_id())``."""
    return current().domain(k)


def ros_env(k: int = 0, **extra) -> dict:
    """The environment for a subprocess of the current test module: its DDS domain, localhost discovery."""
    return current().env(k, **extra)
