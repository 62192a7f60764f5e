"""The ``optosphere`` command (docs/conventions.md §4): one module per subcommand, each with ``add_parser(sub)``
and ``run(args) -> exit status``.

Exit status 0 on success, 2 for bad input or usage (one line on stderr naming the file and
the row or field at fault), 1 for an internal error.  A new command is a new module here and
one entry in :data:`COMMANDS`; it follows the habits of docs/conventions.md §4 by using the
helpers of :mod:`._common` (``add_out``, ``add_verbosity``, ``check_output``, ``Progress``),
and ``tests/test_cli_conventions.py`` checks every command for them.
"""

from __future__ import annotations

import argparse
import os
import sys
import warnings

from .. import __version__
from ..errors import InputError
from . import calibrate, compare, convert, design, emulate, estimate, faults, record, replay, reproduce, simulate, study
from ._common import EXIT_INPUT, EXIT_INTERNAL, EXIT_OK, Parser, Progress, UsageError, prefix

__all__ = ["main", "entry", "build_parser", "Progress", "COMMANDS", "EXIT_OK", "EXIT_INPUT", "EXIT_INTERNAL"]

#: The subcommands, in the order ``--help`` lists them: (name, module).
COMMANDS = (
    ("simulate", simulate),
    ("estimate", estimate),
    ("compare", compare),
    ("calibrate", calibrate),
    ("reproduce", reproduce),
    ("faults", faults),
    ("convert", convert),
    ("design", design),
    ("study", study),
    ("record", record),
    ("replay", replay),
    ("emulate", emulate),
)


def build_parser() -> argparse.ArgumentParser:
    p = Parser(prog="optosphere", description=(
        "Attitude of a sphere's shell from optical displacement sensors, and the sensors' calibration. "
        "Conventions and file formats: docs/conventions.md."))
    p.add_argument("-V", "--version", action="version", version=f"optosphere {__version__}",
                   help="print the version and exit")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    for _, module in COMMANDS:
        module.add_parser(sub).set_defaults(func=module.run)
    return p


def main(argv=None) -> int:
    """Run the command line with ``argv`` (default ``sys.argv[1:]``); returns the exit status.

    Every message has the prefix ``optosphere <command>: `` (docs/conventions.md §4); warnings
    are printed when they happen, whatever ``--quiet`` says.
    """
    parser = build_parser()
    command = None
    shown: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None):
        text = f"{prefix(command)}warning: {message}"
        if text not in shown:  # the same warning from every chunk of a long log: once
            shown.add(text)
            print(text, file=sys.stderr, flush=True)

    with warnings.catch_warnings():
        warnings.simplefilter("always")
        warnings.showwarning = show
        try:
            try:
                a = parser.parse_args(argv)
            except UsageError as exc:
                print(str(exc), file=sys.stderr)
                return EXIT_INPUT
            if a.command is None:
                parser.print_help(sys.stderr)
                return EXIT_INPUT
            command = a.command
            status = a.func(a)
        except InputError as exc:
            status = EXIT_INPUT
            print(f"{prefix(command)}error: {exc}", file=sys.stderr)
        except OSError as exc:  # cannot create or write an output: the user's to fix
            status = EXIT_INPUT
            where = f"{exc.filename}: " if exc.filename else ""
            print(f"{prefix(command)}error: {where}{exc.strerror or exc}", file=sys.stderr)
        except KeyboardInterrupt:
            print(f"{prefix(command)}interrupted; nothing was half-written", file=sys.stderr)
            status = 130
        except SystemExit:
            raise
        except Exception as exc:  # noqa: BLE001 -- the contract says exit 1, with a hint
            if os.environ.get("OPTOSPHERE_DEBUG"):
                raise
            print(f"{prefix(command)}internal error: {type(exc).__name__}: {exc} "
                  "(please report it; set OPTOSPHERE_DEBUG=1 for the traceback)", file=sys.stderr)
            status = EXIT_INTERNAL
    return status


def entry() -> None:
    sys.exit(main())

