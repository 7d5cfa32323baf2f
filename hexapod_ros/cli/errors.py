"""One mapping of exceptions to one clear line for every command-line tool of the package.

Bad input (a file that is missing, unreadable, a directory, binary or not UTF-8; a key or value out of range; an
option that is NaN, infinite, negative where it must not be, or absurdly large; an output path under a file) ends the
command with exit status 2 and one line on stderr, ``PROG: error: MESSAGE``, where MESSAGE names the file, the key or
the option at fault. Every error class of the package derives from ValueError (ConfigError, BagError,
TrajectoryError, ...), so the mapping is:

=====================================  ======  =================================================================
exception                              status  line
=====================================  ======  =================================================================
ValueError (and every package error)   2       its message, on one line
OSError                                2       ``FILE: STRERROR`` (the file named by the error)
MemoryError, OverflowError             2       the input asks for more than the machine can hold
KeyboardInterrupt                      130     ``interrupted``
anything else                          3       ``internal error: TYPE: MESSAGE`` (a bug: HEXAPOD_TRACEBACK=1
                                               shows the traceback)
=====================================  ======  =================================================================

A command that writes an output (``run(..., out=PATH)``) and fails while writing (a full disk: ENOSPC, a quota, an
I/O error) or later leaves nothing half-written when it created ``PATH``: ``PATH`` is removed (an existing directory
is left alone, and the line says its new files may be incomplete); the line names ``PATH`` when the error itself
names no file (a buffered write).

Usage errors go through :class:`Parser`, which prints one line too (instead of argparse's usage block) and exits 2.
Commands validate their options (:func:`number`, :func:`whole`) and output locations (:func:`check_out_dir`)
before they compute or write anything, so that bad input leaves nothing half-written.
"""
from __future__ import annotations

import argparse
import math
import os
import shutil
import sys
from pathlib import Path

from hexapod_ros.io.paths import check_in_path, check_out_dir, check_out_file  # re-exported: the commands' API

__all__ = ["EXIT_BAD_INPUT", "EXIT_INTERNAL", "Parser", "number", "whole", "check_out_dir", "check_out_file",
           "check_in_path",
           "one_line", "describe", "run"]

EXIT_BAD_INPUT = 2
EXIT_INTERNAL = 3
EXIT_INTERRUPTED = 130


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose usage errors are one line, ``PROG: error: MESSAGE (see PROG --help)``, exit 2."""

    def error(self, message):  # noqa: D401 - argparse's hook
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {one_line(message)} (see {self.prog} --help)\n")


def number(lo: float | None = None, hi: float | None = None, unit: str = "", *, lo_open: bool = False,
           hi_open: bool = False, why: str = ""):
    """An argparse type: a finite float in [lo, hi] (``lo_open``, ``hi_open``: that end excluded); NaN and
    infinities refused."""
    u = f" {unit}" if unit else ""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number{u}, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"expected a finite number{u}, got {text!r}")
        low_bad = lo is not None and (v <= lo if lo_open else v < lo)
        high_bad = hi is not None and (v >= hi if hi_open else v > hi)
        if low_bad or high_bad:
            rng = (f"{'more than' if lo_open else 'from'} {lo:g}" if lo is not None else "")
            if hi is not None:
                joint = (" and at most " if lo_open else " to ") if lo is not None else "at most "
                rng += (" to below " if lo is not None else "below ") if hi_open else joint
                rng += f"{hi:g}"
            raise argparse.ArgumentTypeError(f"expected {rng.strip()}{u}{f' ({why})' if why else ''}, got {text}")
        return v
    parse.__name__ = "number"
    return parse


def whole(lo: int | None = None, hi: int | None = None, what: str = ""):
    """An argparse type: a whole number in [lo, hi]."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            rng = " to ".join(str(b) for b in (lo, hi) if b is not None)
            word = "from " if lo is not None and hi is not None else ("at least " if lo is not None else "at most ")
            raise argparse.ArgumentTypeError(f"expected a whole number {word}{rng}{f' ({what})' if what else ''}, "
                                             f"got {v}")
        return v
    parse.__name__ = "whole number"
    return parse


def one_line(text) -> str:
    """``text`` on one line (newlines and runs of blanks folded)."""
    return " ".join(str(text).split())


def describe(exc: BaseException) -> str:
    """The one line that tells an operator what is wrong (see the module docstring)."""
    if isinstance(exc, UnicodeDecodeError):
        return one_line(f"a file is not UTF-8 text (byte 0x{exc.object[exc.start]:02x} at offset {exc.start})")
    if isinstance(exc, OSError) and exc.filename is not None:
        names = str(exc.filename) + (f" -> {exc.filename2}" if exc.filename2 else "")
        reason = exc.strerror or str(exc)
        if isinstance(exc, NotADirectoryError):
            reason += " (a part of the path is a file)"
        return one_line(f"{names}: {reason}")
    if isinstance(exc, MemoryError):
        return "not enough memory: an input (a size, a rate, a count) asks for more than this machine holds"
    if isinstance(exc, OverflowError):
        return one_line(f"a number is too large: {exc}")
    return one_line(exc) or type(exc).__name__


def _remove_partial(out: Path, existed: bool, writing: bool) -> str:
    """Remove ``out`` after a failed command when the command created it (a directory that existed before is left
    alone: other files, even a recording in progress, may live there; ``writing``: the failure may have come
    while writing into it); returns a note for the error line."""
    try:
        if existed:
            return (f"; files written in {out} before the failure may be incomplete"
                    if writing and out.is_dir() else "")
        if not out.exists():
            return ""
        if out.is_dir():
            shutil.rmtree(out, ignore_errors=True)
        else:
            out.unlink()
        return f"; {out} removed (nothing half-written)" if not out.exists() else ""
    except OSError:
        return ""


def run(prog: str, fn, *args, out=None, **kwargs) -> int:
    """``fn(*args, **kwargs)`` with every exception mapped to one line on stderr and an exit status; ``out``: the
    command's output path, cleaned up when it fails (see the module docstring)."""
    out = Path(out) if out else None
    existed = out is None or out.exists()

    def clean(writing: bool = True) -> str:
        return _remove_partial(out, existed, writing) if out is not None else ""
    try:
        return fn(*args, **kwargs)
    except KeyboardInterrupt:
        print(f"{prog}: interrupted{clean()}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except (ValueError, OSError, MemoryError, OverflowError) as exc:
        line = describe(exc)
        if isinstance(exc, OSError) and exc.filename is None and out is not None:
            line = f"{out}: {exc.strerror or exc} (writing the output)"
        print(f"{prog}: error: {line}{clean(not isinstance(exc, ValueError))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception as exc:  # noqa: BLE001 - no traceback reaches an operator
        if os.environ.get("HEXAPOD_TRACEBACK"):
            raise
        print(f"{prog}: internal error: {type(exc).__name__}: {describe(exc)} (a bug; HEXAPOD_TRACEBACK=1 "
              f"shows the traceback){clean()}", file=sys.stderr)
        return EXIT_INTERNAL
