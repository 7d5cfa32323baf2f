"""The project's disk caches: one folder rule, one content-hash key, one atomic ``.npz`` write, one look-up rule.

Used by the yoke clearance table (:mod:`hexapod_ros.io.clearance_file`) and by the panel-code hydrodynamics
(:mod:`hexapod_ros.io.hydro_file`):

- :func:`cache_folder`: ``$HEXAPOD_CACHE`` if set, else ``~/.cache/hexapod_ros`` (optionally a sub-folder of it);
- :func:`content_key`: sha256 of a JSON document of everything the cached result depends on;
- :func:`save_npz_atomic`: the file is written to a temporary file in the same folder and moved into place with
  ``os.replace``, so a reader (or a concurrent writer) never sees a half-written file;
- :func:`load_or_compute`: a missing, unreadable, stale or corrupt file is recomputed and written again.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Any, Callable, TypeVar

import numpy as np

__all__ = ["cache_folder", "content_key", "save_npz_atomic", "load_or_compute"]

T = TypeVar("T")


def cache_folder(sub: str | None = None) -> Path:
    """``$HEXAPOD_CACHE`` if set, else ``~/.cache/hexapod_ros``; with ``sub`` that folder's sub-folder ``sub``."""
    env = os.environ.get("HEXAPOD_CACHE")
    root = Path(env).expanduser() if env else Path.home() / ".cache" / "hexapod_ros"
    return root / sub if sub else root


def content_key(doc: Any, *, separators: tuple[str, str] | None = None, length: int | None = None) -> str:
    """sha256 hex digest of ``json.dumps(doc, sort_keys=True, separators=separators)``, cut to ``length`` digits.

    ``doc`` holds everything the cached result depends on (parameters, format version, library versions), written
    canonically by the caller (e.g. floats by their ``repr``), so that equal inputs give equal keys.
    """
    blob = json.dumps(doc, sort_keys=True, separators=separators).encode()
    digest = hashlib.sha256(blob).hexdigest()
    return digest[:length] if length is not None else digest


def save_npz_atomic(path, **arrays) -> Path:
    """``np.savez`` into a temporary file in ``path``'s folder, fsync, then ``os.replace`` into place (mode 0644: a
    cache may be shared). On any error the temporary file is removed and the error raised."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    return path


def load_or_compute(path: Path, load: Callable[[Path], T], compute: Callable[[], T],
                    save: Callable[[Path, T], Any], *, unwritable_warning: str | None = None) -> tuple[T, bool]:
    """``(value, computed)``: ``load(path)`` if that works, else ``compute()`` saved with ``save(path, value)``.

    ``load`` raises OSError or ValueError for a file that is missing, unreadable, corrupt, of another format or
    for other inputs (its key does not match): the value is then recomputed and the file written again. A write
    that fails with OSError is raised, or, with ``unwritable_warning`` (what is not cached, e.g. "clearance
    table"), only warned about with a ``RuntimeWarning``: the value is still good, only not cached.
    """
    path = Path(path)
    if path.is_file():
        try:
            return load(path), False
        except (OSError, ValueError):
            pass  # stale or broken: recompute below
    value = compute()
    try:
        save(path, value)
    except OSError as exc:
        if unwritable_warning is None:
            raise
        # stacklevel 3: the caller of the function that asked for the cached value
        warnings.warn(f"{unwritable_warning} not cached: cannot write {path}: {exc}", RuntimeWarning, stacklevel=3)
    return value, True
