"""The one disk-cache helper (hexapod_ros/io/cache.py): folder rule, content-hash key, atomic .npz write, and the
look-up that recomputes a missing, stale or corrupt file."""
from __future__ import annotations

import hashlib
import json
import os
import stat
import warnings

import numpy as np
import pytest

from hexapod_ros.core.clearance import TABLE_FORMAT, YokeGeometry
from hexapod_ros.io import cache


# ------------------------------------------------------------------------------------------------- folder rule
def test_cache_folder_from_environment(tmp_path, monkeypatch):
    monkeypatch.setenv("HEXAPOD_CACHE", str(tmp_path / "c"))
    assert cache.cache_folder() == tmp_path / "c"
    assert cache.cache_folder("hydro") == tmp_path / "c" / "hydro"
    monkeypatch.setenv("HEXAPOD_CACHE", "~/somewhere")
    assert cache.cache_folder() == cache.Path.home() / "somewhere"
    monkeypatch.delenv("HEXAPOD_CACHE")
    assert cache.cache_folder() == cache.Path.home() / ".cache" / "hexapod_ros"
    assert cache.cache_folder("hydro") == cache.Path.home() / ".cache" / "hexapod_ros" / "hydro"


# ---------------------------------------------------------------------------------------------------- the key
def test_content_key_is_the_sha256_of_the_canonical_json():
    doc = {"b": [1, "2.5"], "a": None, "format": 1}
    assert cache.content_key(doc) == hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()
    # the order of the keys does not matter, every value does
    assert cache.content_key({"format": 1, "a": None, "b": [1, "2.5"]}) == cache.content_key(doc)
    assert cache.content_key({**doc, "b": [1, "2.6"]}) != cache.content_key(doc)
    assert len(cache.content_key(doc)) == 64
    short = cache.content_key(doc, separators=(",", ":"), length=16)
    assert len(short) == 16 and short != cache.content_key(doc)[:16]  # compact JSON is another text


def test_content_key_matches_the_clearance_table_key():
    """The yoke geometry's key (core) is the same content hash: compact canonical JSON, 16 hex digits."""
    g = YokeGeometry()
    canon = {k: (f"{v:.12g}" if isinstance(v, float) else int(v)) for k, v in g.as_dict().items()}
    canon.update(step_deg="0.5", max_deg="90", format=TABLE_FORMAT)
    assert cache.content_key(canon, separators=(",", ":"), length=16) == g.key(0.5, 90.0)


# -------------------------------------------------------------------------------------------- the atomic write
def test_save_npz_atomic_writes_a_readable_shared_file(tmp_path):
    path = tmp_path / "sub" / "dir" / "x.npz"
    out = cache.save_npz_atomic(path, a=np.arange(5.0), key=np.str_("k"))
    assert out == path
    with np.load(path, allow_pickle=False) as z:
        assert z["a"].tolist() == [0.0, 1.0, 2.0, 3.0, 4.0] and str(z["key"]) == "k"
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o644
    assert sorted(p.name for p in path.parent.iterdir()) == ["x.npz"]  # no temporary file left


class _Unsavable:
    def __array__(self, *args, **kwargs):
        raise RuntimeError("cannot be an array")


def test_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "x.npz"
    cache.save_npz_atomic(path, a=np.ones(3))
    before = path.read_bytes()
    with pytest.raises(RuntimeError, match="cannot be an array"):
        cache.save_npz_atomic(path, a=np.zeros(3), b=_Unsavable())
    assert path.read_bytes() == before  # a reader never sees half a file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x.npz"]


# ------------------------------------------------------------------------------------------------- the look-up
class _Store:
    """A load / compute / save triple over one .npz, counting the computations."""

    def __init__(self, key: str):
        self.key = key
        self.computed = 0

    def load(self, path):
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["key"]) != self.key:
                    raise ValueError("another key")
                return float(z["value"])
        except (OSError, ValueError):
            raise
        except Exception as exc:  # a corrupt zip and the like
            raise ValueError(str(exc)) from exc

    def compute(self):
        self.computed += 1
        return 42.0

    def save(self, path, value):
        cache.save_npz_atomic(path, key=np.str_(self.key), value=np.float64(value))


def test_load_or_compute_computes_once_then_loads(tmp_path):
    s = _Store("k1")
    path = tmp_path / "v.npz"
    assert cache.load_or_compute(path, s.load, s.compute, s.save) == (42.0, True)
    assert path.is_file()
    assert cache.load_or_compute(path, s.load, s.compute, s.save) == (42.0, False)
    assert s.computed == 1


@pytest.mark.parametrize("damage", [b"not an npz", b"PK\x03\x04 truncated zip", b""])
def test_corrupt_file_is_recomputed_and_rewritten(tmp_path, damage):
    s = _Store("k1")
    path = tmp_path / "v.npz"
    cache.load_or_compute(path, s.load, s.compute, s.save)
    path.write_bytes(damage)
    assert cache.load_or_compute(path, s.load, s.compute, s.save) == (42.0, True)
    assert s.computed == 2
    assert s.load(path) == 42.0  # the file is good again


def test_stale_file_of_another_key_is_recomputed(tmp_path):
    path = tmp_path / "v.npz"
    cache.load_or_compute(path, _Store("old").load, _Store("old").compute, _Store("old").save)
    s = _Store("new")
    assert cache.load_or_compute(path, s.load, s.compute, s.save) == (42.0, True)
    assert s.computed == 1


def test_unwritable_cache_raises_or_warns(tmp_path):
    blocker = tmp_path / "blocker"
    blocker.write_text("a file where the cache folder should be")  # unwritable even for root
    path = blocker / "v.npz"
    s = _Store("k")
    with pytest.raises(OSError):
        cache.load_or_compute(path, s.load, s.compute, s.save)
    with pytest.warns(RuntimeWarning, match=r"^thing not cached: cannot write .*v\.npz"):
        assert cache.load_or_compute(path, s.load, s.compute, s.save, unwritable_warning="thing") == (42.0, True)


def test_a_load_error_other_than_a_bad_file_is_not_hidden(tmp_path):
    path = tmp_path / "v.npz"
    _Store("k").save(path, 1.0)

    def broken(_path):
        raise TypeError("a bug in the reader")

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(TypeError, match="a bug in the reader"):
            cache.load_or_compute(path, broken, lambda: 0.0, lambda p, v: None)
