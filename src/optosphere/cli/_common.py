"""What every command shares: exit codes, the argument parser, argument types, progress, output checks."""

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


class UsageError(Exception):
    pass


class Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse prints usage + exits 2; we want one line, same status
        raise UsageError(f"{self.prog}: {message} (see --help)")


class Progress:
    """Stage messages on stderr for long runs: what is being done, how far, how long it took."""

    def __init__(self, quiet: bool = False, stream=None):
        self.quiet = quiet
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()

    def say(self, msg: str) -> None:
        if not self.quiet:
            print(msg, file=self.stream, flush=True)

    @contextmanager
    def stage(self, what: str):
        t0 = time.perf_counter()
        if not self.quiet and self.tty:
            print(f"{what} ...", end="\r", file=self.stream, flush=True)
        yield
        self.say(f"{what}: {time.perf_counter() - t0:.2f} s")

    def rows(self, what: str):
        """A callback(done, total) that shows percentages on a terminal."""
        def cb(done, total):
            if not self.quiet and self.tty and total:
                print(f"{what} ... {100 * done / total:5.1f} %", end="\r", file=self.stream, flush=True)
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


def check_output(path, what: str = "--out") -> None:
    """Refuse an output path that cannot be written, before any work is done."""
    p = Path(path)
    if p.is_dir():
        raise InputError(f"{what} {p} is a folder; give a file name", path=p)
    parent = p.parent if str(p.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"cannot create the folder for {what}: {exc.strerror}", path=parent) from None
    if not os.access(parent, os.W_OK):
        raise InputError(f"cannot write into the folder of {what}", path=parent)


def add_time_unit(parser) -> None:
    """``--time-unit``: the unit of the log's t column, converted to seconds on reading."""
    parser.add_argument("--time-unit", default="s", choices=["s", "ms", "us"],
                        help="unit of the log's t column (default s, the format's unit; ms or us are converted)")


def load_layout(path):
    """The layout file given on the command line."""
    from ..geometry.layout import Layout

    return Layout.from_toml(path)
