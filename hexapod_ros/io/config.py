"""Reading and validating the YAML files under ``config/``.

Every error names the file and the dotted key that is wrong, so that an operator can fix the file without reading
code: ``config/hexapod.yaml: hexapod.actuator.stroke: expected a number > 0, got -0.475``.
"""
from __future__ import annotations

import difflib
import math
import stat
from pathlib import Path
from typing import Any, Mapping, Sequence

import yaml

__all__ = ["ConfigError", "Section", "load_yaml", "parse_yaml", "read_text", "nearest", "config_dir", "check_ranges",
           "MAX_TEXT_BYTES"]

#: Largest text file read (set-ups, configs, designs, models, CSVs): far above any real one (the largest shipped
#: is a few kB, a 10-minute 1 kHz trajectory CSV is about 60 MB), below what would exhaust the memory.
MAX_TEXT_BYTES = 256 << 20


class ConfigError(ValueError):
    """A configuration file is missing, malformed, or holds a value out of range."""


def config_dir() -> Path:
    """The ``config/`` folder of the source tree, or the installed share folder under colcon."""
    package = Path(__file__).resolve().parents[1]
    for cand in (package.parent / "config", package.parent.parent / "share" / "hexapod_ros" / "config"):
        if cand.is_dir():
            return cand
    try:  # installed by colcon: <prefix>/share/hexapod_ros/config
        # optional: ament_index_python exists only with a ROS install, needed only without a source tree
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("hexapod_ros")) / "config"
    except Exception as exc:  # pragma: no cover - only without a source tree or a ROS install
        raise ConfigError(f"cannot find the hexapod_ros config/ folder ({exc})") from exc


def read_text(path: str | Path, error=None) -> str:
    """The UTF-8 text of ``path``; a missing, unreadable, directory or non-UTF-8 file raises ``error`` (default
    :class:`ConfigError`) naming the file."""
    error = error or ConfigError
    path = Path(path)
    try:
        st = path.stat()
        if path.is_dir():
            raise IsADirectoryError(path)
        if not stat.S_ISREG(st.st_mode):
            raise error(f"{path}: cannot read: not a regular file (a device, pipe or socket)")
        if st.st_size > MAX_TEXT_BYTES:
            raise error(f"{path}: cannot read: {st.st_size / 2**20:.0f} MiB, more than the {MAX_TEXT_BYTES >> 20} "
                        "MiB a text input may have (not the file meant?)")
        return path.read_text(encoding="utf-8")
    except IsADirectoryError:
        raise error(f"{path}: cannot read: is a directory, not a file") from None
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except UnicodeDecodeError as exc:
        raise error(f"{path}: not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start}): "
                    "a binary file, or text saved in another encoding") from None


def check_ranges(where: str, values: Mapping[str, Any], ranges: Mapping[str, tuple]) -> None:
    """Check numeric values (node parameters) against ``{name: (lo, hi, unit)}``: finite, ``lo < value <= hi``
    (``lo`` excluded, so 0 for "> 0"; ``lo`` None for no lower bound; a 4th item True includes ``lo``); raises
    :class:`ConfigError` ``WHERE 'name': expected ..., got ...``."""
    for name, (lo, hi, unit, *incl) in ranges.items():
        v = values[name]
        u = f" {unit}" if unit else ""
        low_ok = lo is None or (v >= lo if incl and incl[0] else v > lo)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not low_ok \
                or v > hi:
            rng = (f"at most {hi:g}{u}" if lo is None else f"{lo:g} to {hi:g}{u}" if incl and incl[0] else
                   f"more than {lo:g} and at most {hi:g}{u}")
            raise ConfigError(f"{where} '{name}': expected a number {rng}, got {v!r}")


def nearest(key: str, known) -> str:
    """`` (did you mean 'x'?)`` for the known key closest to ``key`` (difflib), or an empty string."""
    close = difflib.get_close_matches(str(key), [str(k) for k in known], n=1, cutoff=0.6)
    return f" (did you mean '{close[0]}'?)" if close else ""


def parse_yaml(text: str, where: str):
    """The YAML document of ``text``; malformed YAML raises :class:`ConfigError` naming ``where``, line and column."""
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        at = f" (line {mark.line + 1}, column {mark.column + 1})" if mark else ""
        raise ConfigError(f"{where}: malformed YAML{at}: {getattr(exc, 'problem', None) or exc}") from None


def load_yaml(path: str | Path) -> "Section":
    """Load a YAML mapping from ``path`` as a :class:`Section`, with errors naming the file."""
    path = Path(path)
    text = read_text(path)
    data = parse_yaml(text, str(path))
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(data).__name__}")
    return Section(data, str(path), "")


class Section:
    """A mapping from a config file with typed, validating getters.

    ``where`` is the file name and ``prefix`` the dotted path of this section, used in every error message.
    """

    def __init__(self, data: Mapping[str, Any], where: str = "<config>", prefix: str = ""):
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: {prefix or '<top>'}: expected a mapping, got {type(data).__name__}")
        self.data = data
        self.where = where
        self.prefix = prefix

    def _key(self, key: str) -> str:
        return f"{self.prefix}.{key}" if self.prefix else key

    def error(self, key: str, msg: str) -> ConfigError:
        return ConfigError(f"{self.where}: {self._key(key)}: {msg}")

    def has(self, key: str) -> bool:
        return key in self.data and self.data[key] is not None

    def raw(self, key: str, default: Any = ...) -> Any:
        if key not in self.data or self.data[key] is None:
            if default is ...:
                raise self.error(key, "missing (required)")
            return default
        return self.data[key]

    def section(self, key: str, optional: bool = False) -> "Section | None":
        if optional and not self.has(key):
            return None
        value = self.raw(key)
        if not isinstance(value, Mapping):
            raise self.error(key, f"expected a mapping, got {type(value).__name__}")
        return Section(value, self.where, self._key(key))

    def _not_a_number(self, key: str, value: Any) -> ConfigError:
        if isinstance(value, str):
            try:
                float(value)
            except ValueError:
                pass
            else:  # YAML 1.1 reads 1e3 (no dot) as text
                return self.error(key, f"expected a number, got the text {value!r} (YAML reads an exponent "
                                       f"without a dot as text: write e.g. 1.0e3)")
        return self.error(key, f"expected a number, got {value!r}")

    def number(self, key: str, default: Any = ..., *, gt: float | None = None, ge: float | None = None,
               lt: float | None = None, le: float | None = None) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self._not_a_number(key, value)
        try:
            value = float(value)
        except OverflowError:
            raise self.error(key, f"expected a finite number, got a {len(str(abs(value)))}-digit integer") from None
        if not math.isfinite(value):
            raise self.error(key, f"expected a finite number, got {value!r}")
        for bound, ok, word in ((gt, lambda b: value > b, ">"), (ge, lambda b: value >= b, ">="),
                                (lt, lambda b: value < b, "<"), (le, lambda b: value <= b, "<=")):
            if bound is not None and not ok(bound):
                raise self.error(key, f"expected a number {word} {bound:g}, got {value:g}")
        return value

    def within(self, key: str, lo: float, hi: float, unit: str = "", why: str = "", default: Any = ...) -> float:
        """A finite number in [lo, hi]; the error states the range, its unit and why it is the range."""
        value = self.number(key, default)
        if not lo <= value <= hi:
            u = f" {unit}" if unit else ""
            raise self.error(key, f"expected {lo:g} to {hi:g}{u}{f' ({why})' if why else ''}, got {value:g}")
        return value

    def integer(self, key: str, default: Any = ..., *, ge: int | None = None) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected a whole number, got {value!r}")
        if ge is not None and value < ge:
            raise self.error(key, f"expected a whole number >= {ge}, got {value}")
        return int(value)

    def string(self, key: str, default: Any = ..., choices: Sequence[str] | None = None) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise self.error(key, f"expected a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.error(key, f"expected one of {', '.join(choices)}, got {value!r}")
        return value

    def boolean(self, key: str, default: Any = ...) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {value!r}")
        return value

    def vector(self, key: str, length: int, default: Any = ...) -> tuple[float, ...]:
        value = self.raw(key, default)
        if (not isinstance(value, Sequence) or isinstance(value, str) or len(value) != length
                or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in value)):
            raise self.error(key, f"expected a list of {length} numbers, got {value!r}")
        if not all(isinstance(v, float) or abs(v) < 1e300 for v in value) or not all(
                math.isfinite(float(v)) for v in value):
            raise self.error(key, f"expected finite numbers, got {value!r}")
        return tuple(float(v) for v in value)

    def matrix(self, key: str, rows: int, cols: int, default: Any = ...) -> tuple[tuple[float, ...], ...]:
        value = self.raw(key, default)
        if not isinstance(value, Sequence) or isinstance(value, str) or len(value) != rows:
            raise self.error(key, f"expected {rows} rows of {cols} numbers, got {value!r}")
        out = []
        for i, row in enumerate(value):
            out.append(Section({"row": row}, self.where, self._key(f"{key}[{i}]")).vector("row", cols))
        return tuple(out)

    def check_unknown(self, known: Sequence[str]) -> None:
        """Reject keys this section does not know: a typo must not silently fall back to a default."""
        unknown = sorted(set(self.data) - set(known), key=str)
        if unknown:
            named = ", ".join(f"{k}{nearest(k, known)}" for k in unknown)
            raise ConfigError(f"{self.where}: {self.prefix or '<top>'}: unknown key(s) {named} "
                              f"(known: {', '.join(map(str, known))})")
