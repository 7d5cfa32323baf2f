"""Checks of input and output paths before any work (a missing input, a directory where a file is needed, an
output location that cannot be written), each raising :class:`hexapod_ros.io.config.ConfigError` naming the path:
shared by the command-line tools (:mod:`hexapod_ros.cli.errors`) and the nodes."""
from __future__ import annotations

import os
from pathlib import Path

from hexapod_ros.io.config import ConfigError

__all__ = ["check_out_dir", "check_out_file", "check_in_path", "check_readable"]


def check_out_dir(path, flag: str = "--out", *, new: bool = False) -> Path:
    """Refuse, before any work, an output location that cannot be written: a file where the directory should be, a
    file among its parents, an unwritable parent, or (``new``) a path that exists already."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ConfigError(f"{flag} {p}: exists and is not a directory")
    if new and p.exists():
        raise ConfigError(f"{flag} {p}: exists already, not overwriting (give a new path)")
    a = p.parent if not p.exists() else p
    while not a.exists() and a != a.parent:
        a = a.parent
    if a.exists() and not a.is_dir():
        raise ConfigError(f"{flag} {p}: {a} is a file, not a directory")
    if not os.access(a, os.W_OK | os.X_OK):
        raise ConfigError(f"{flag} {p}: {a} is not writable")
    return p


def check_out_file(path, flag: str = "--out") -> Path:
    """Refuse, before any work, an output file that cannot be written: a directory in its place, or a parent that
    is a file, missing or unwritable."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{flag} {p}: is a directory, not a file")
    parent = p.parent
    if not parent.exists():
        a = parent
        while not a.exists() and a != a.parent:
            a = a.parent
        if a.exists() and not a.is_dir():
            raise ConfigError(f"{flag} {p}: {a} is a file, not a directory")
        raise ConfigError(f"{flag} {p}: no directory {parent}")
    if not parent.is_dir():
        raise ConfigError(f"{flag} {p}: {parent} is a file, not a directory")
    if not os.access(parent, os.W_OK | os.X_OK) or (p.exists() and not os.access(p, os.W_OK)):
        raise ConfigError(f"{flag} {p}: not writable")
    return p


def check_in_path(path, what: str = "file", *, directory_ok: bool = False) -> Path:
    """Refuse a missing input, or a directory where a file is needed, naming it."""
    p = Path(path)
    if not p.exists():
        raise ConfigError(f"{p}: no such {what}")
    if p.is_dir() and not directory_ok:
        raise ConfigError(f"{p}: is a directory, not a {what}")
    return p


def check_readable(path: Path, error=ValueError) -> None:
    """Raise ``error("PATH: cannot read: why")`` unless ``path`` opens for reading."""
    try:
        with Path(path).open("rb"):
            pass
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from None
