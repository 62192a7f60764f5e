"""What every command shares: exit codes, the parser, argument types, messages, output checks.

The habits every command follows (docs/conventions.md §4), and the helpers that give them:

- results and tables on stdout, everything else on stderr: :class:`Progress` (``result`` for
  the former; ``say``, ``detail`` and ``warn`` for the latter);
- one prefix for every message, ``optosphere <command>: [warning: |error: ]...``: :func:`prefix`;
- ``-o/--out``, ``--force``, ``-q/--quiet`` (never hides a warning), ``-v/--verbose``:
  :func:`add_out` and :func:`add_verbosity`;
- ``-`` for stdin / stdout (the readers and writers of :mod:`optosphere.io` take it);
- an output is never an input (also through links or other spellings) and replaces an existing
  file only of its own kind unless ``--force``: :func:`check_output`.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from ..errors import InputError

EXIT_OK, EXIT_INTERNAL, EXIT_INPUT = 0, 1, 2
PROG = "optosphere"
STDIO = "-"


class UsageError(Exception):
    pass


class Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse prints usage + exits 2; we want one line, same status
        raise UsageError(f"{self.prog}: error: {message} (see --help)")


def prefix(command: str | None) -> str:
    """``optosphere <command>: `` -- the start of every message a command prints."""
    return f"{PROG} {command}: " if command else f"{PROG}: "


def add_verbosity(p) -> None:
    """``-q/--quiet`` and ``-v/--verbose`` (every command has them)."""
    g = p.add_mutually_exclusive_group()
    g.add_argument("-q", "--quiet", action="store_true",
                   help="no progress messages (warnings and errors are still printed)")
    g.add_argument("-v", "--verbose", action="store_true", help="say more about what is done")


def add_out(p, metavar: str, help: str, *, required: bool = True, default=None) -> None:
    """``-o/--out`` and ``--force`` (every command that writes files has them)."""
    p.add_argument("-o", "--out", required=required, default=default, metavar=metavar, help=help)
    p.add_argument("--force", action="store_true",
                   help="replace an existing output even if it is another kind of file (never an input)")


class Progress:
    """The messages of one command: progress and diagnostics on stderr, results on stdout.

    Parameters
    ----------
    quiet : bool
        Silence progress (``say``, ``stage``); never ``warn`` or ``result``.
    stream : file, optional
        Where progress goes (default ``sys.stderr``).
    command : str, optional
        The subcommand, for the message prefix ``optosphere <command>: ``.
    verbose : bool
        Print ``detail`` messages too.
    stdout_taken : bool
        A result file is being written to stdout (``-o -``): results go to stderr instead.
    """

    def __init__(self, quiet: bool = False, stream=None, *, command: str | None = None, verbose: bool = False,
                 stdout_taken: bool = False):
        self.quiet = quiet
        self.verbose = verbose and not quiet
        self._stream = stream
        self.command = command
        self.stdout_taken = stdout_taken
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    @classmethod
    def from_args(cls, a, *, stdout_taken: bool | None = None) -> "Progress":
        """From a command's parsed arguments (``quiet``, ``verbose``, ``command``, ``out``)."""
        if stdout_taken is None:
            stdout_taken = getattr(a, "out", None) == STDIO
        return cls(getattr(a, "quiet", False), command=getattr(a, "command", None),
                   verbose=getattr(a, "verbose", False), stdout_taken=stdout_taken)

    @property
    def stream(self):
        return self._stream or sys.stderr  # looked up late: tests swap sys.stderr

    @property
    def prefix(self) -> str:
        return prefix(self.command)

    def say(self, msg: str) -> None:
        """Progress or a summary line (stderr), unless quiet."""
        if not self.quiet:
            print(self.prefix + msg, file=self.stream, flush=True)

    def detail(self, msg: str) -> None:
        """Only with --verbose (stderr)."""
        if self.verbose:
            print(self.prefix + msg, file=self.stream, flush=True)

    def warn(self, msg: str) -> None:
        """A warning changes what a result means: always printed (stderr), quiet or not."""
        print(f"{self.prefix}warning: {msg}", file=self.stream, flush=True)

    def result(self, text: str) -> None:
        """A result or table: stdout (stderr when stdout carries a result file)."""
        print(text, file=sys.stderr if self.stdout_taken else sys.stdout, flush=True)

    @contextmanager
    def stage(self, what: str):
        t0 = time.perf_counter()
        if not self.quiet and self.tty:
            print(f"{self.prefix}{what} ...", end="\r", file=self.stream, flush=True)
        yield
        dt = time.perf_counter() - t0
        if not self.quiet and self.tty:
            print("\r\033[K", end="", file=self.stream, flush=True)  # clear the "... " line
        # Timings of quick stages are noise to most users: shown with --verbose, or when slow.
        (self.say if dt >= 1.0 else self.detail)(f"{what}: {dt:.2f} s")

    def rows(self, what: str):
        """A callback(done, total) that shows percentages on a terminal."""
        def cb(done, total):
            if not self.quiet and self.tty and total:
                print(f"{self.prefix}{what} ... {100 * done / total:5.1f} %", end="\r", file=self.stream, flush=True)
        return cb


def floats(text: str, what: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip() != ""]
    except ValueError:
        raise InputError(f"{what} must be comma-separated numbers, got {text!r}") from None


def positive(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not (v > 0 and np.isfinite(v)):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


def seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if not 0 <= v < 2**63:
        raise argparse.ArgumentTypeError(f"must be a whole number >= 0, got {text}")
    return v


def count(text: str) -> int:
    v = seed(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {text}")
    return v


# ---------------------------------------------------------------------- outputs and inputs

#: Kinds of file :func:`file_kind` tells apart, with the words used in messages.
KINDS = {"log": "a sensor log", "attitude": "an attitude file", "layout": "a layout", "png": "a PNG image",
         "csv": "a CSV table", "text": "a text file", "binary": "a binary file"}


def file_kind(path) -> str | None:
    """What an existing file is, from its first bytes: one of :data:`KINDS`, or None if empty.

    ``log``: a CSV whose header has ``t`` and ``*_dx`` columns; ``attitude``: one with
    ``qw``; ``layout``: TOML with ``[[sensor]]``; ``png``; other CSV; text; binary.
    """
    import gzip

    with open(path, "rb") as f:
        head = f.read(65536)
    if head[:2] == b"\x1f\x8b":
        try:
            with gzip.open(path, "rb") as g:
                head = g.read(65536)
        except (OSError, EOFError):
            return "binary"
    if not head:
        return None
    if head.startswith(b"\x89PNG"):
        return "png"
    if head.startswith(b"PAR1"):  # Parquet: the same kinds, told by the column names
        try:
            from ..io.parquet import _open

            return _kind_of_columns(list(_open(path)[1].schema_arrow.names)) or "binary"
        except Exception:  # noqa: BLE001 -- no pyarrow, or damaged: a binary file
            return "binary"
    if b"\x00" in head:
        return "binary"
    text = head.decode("latin-1").lstrip("\ufeff\xef\xbb\xbf")
    if "[[sensor]]" in text:
        return "layout"
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        cols = [c.strip().strip('"') for c in s.split(",")]
        return _kind_of_columns(cols) or ("csv" if len(cols) > 1 else "text")
    return "text"


def _kind_of_columns(cols: list[str]) -> str | None:
    if "qw" in cols and "t" in cols:
        return "attitude"
    if "t" in cols and any(c.endswith("_dx") for c in cols):
        return "log"
    return None


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)  # links, hard links, ./ and ../ spellings
    except OSError:
        return os.path.realpath(a) == os.path.realpath(b)


def check_output(path, what: str = "--out", *, inputs=(), kind: str | None = None, force: bool = False) -> None:
    """Refuse an output that would destroy an input or cannot be written, before any work.

    Parameters
    ----------
    path : the output the user gave (``-``: stdout, always accepted)
    what : how the user gave it, for messages (``--out``, ``--plot``)
    inputs : the files the command reads (``-`` and None are skipped)
    kind : the kind of file written (a key of :data:`KINDS`); an existing output of another
        kind is replaced only with ``force``
    force : the user's ``--force``

    Raises
    ------
    InputError
        The output is one of the inputs (never overridden by ``force``), is a folder, cannot
        be created, or is an existing file of another kind without ``force``.
    """
    if path is None or str(path) == STDIO:
        return
    p = Path(path)
    for inp in inputs:
        if inp is None or str(inp) == STDIO:
            continue
        if _same_file(p, Path(inp)):
            raise InputError(f"{what} is the same file as the input {inp}; writing it would destroy the input "
                             "(give another output name)", path=p)
    if p.is_dir():
        raise InputError(f"{what} {p} is a folder; give a file name", path=p)
    if kind is not None and p.is_file() and not force:
        have = file_kind(p)
        if have is not None and have != kind:
            raise InputError(f"{what} exists and is {KINDS[have]}, not {KINDS[kind]}; give another name, "
                             "or --force to replace it", path=p)
    # Nothing is created here (a refused run leaves no folder behind): the nearest existing
    # folder on the way must be writable; the writer creates the rest.
    parent = Path(os.path.abspath(p)).parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"cannot create the folder for {what}: {parent} is a file", path=p)
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"cannot write {what}: no permission to write in {parent}", path=p)


def check_outputs_in(folder, names_kinds, what: str = "--out", *, inputs=(), force: bool = False) -> None:
    """:func:`check_output` for the files ``names_kinds`` ((name, kind), ...) a command writes into ``folder``."""
    f = Path(folder)
    if f.exists() and not f.is_dir():
        raise InputError(f"{what} must be a folder; this is a file", path=f)
    for name, kind in names_kinds:
        check_output(f / name, f"{what} {f / name}", inputs=inputs, kind=kind, force=force)


def check_stdin(*inputs) -> None:
    """At most one input can be standard input."""
    if sum(1 for i in inputs if i is not None and str(i) == STDIO) > 1:
        raise InputError("only one input can be '-' (standard input)")


def add_time_unit(parser) -> None:
    """``--time-unit``: the unit of the log's t column, converted to seconds on reading."""
    parser.add_argument("--time-unit", default="s", choices=["s", "ms", "us"],
                        help="unit of the log's t column (default s, the format's unit; ms or us are converted)")


def load_layout(path):
    """The layout file given on the command line."""
    from ..geometry.layout import Layout

    return Layout.from_toml(path)
