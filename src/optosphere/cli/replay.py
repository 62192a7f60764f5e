"""``optosphere replay``: a raw link capture into the files ``record`` writes."""

from __future__ import annotations

from pathlib import Path

from ._common import EXIT_OK, add_out, add_verbosity, load_layout
from .record import _attitude, check_new_folder


def add_parser(sub):
    r = sub.add_parser("replay", help="turn a raw link capture (raw.bin) into the files record writes",
                       description="Decode RAW (the raw.bin of a recording, with its raw-events.csv beside it if "
                                   "there) into DIR: the same files record wrote, byte for byte.")
    r.add_argument("raw", metavar="RAW", help="the raw link bytes a recording kept (docs/link.md)")
    r.add_argument("--layout", required=True, metavar="L.toml", help="the instrument (docs/conventions.md §3.1)")
    add_out(r, "DIR", "a new (or empty) folder")
    r.add_argument("--no-monitor", action="store_true", help="attitude without the fault monitor")
    add_verbosity(r)
    return r


def run(a) -> int:
    from ..errors import InputError
    from ..io.recorder import replay

    layout = load_layout(a.layout)
    if not Path(a.raw).is_file():
        raise InputError("no such file", path=a.raw)
    out = check_new_folder(a.out)
    out.mkdir(exist_ok=True)
    proc = replay(a.raw, layout, out, _attitude(layout, a), layout_name=a.layout)
    s = proc.summary()
    print(f"{s['rows']} rows of {layout.n_sensors} sensors -> {out}/; {s['frames']} frames, lost {s['lost']}, "
          f"CRC errors {s['crc_errors']}, resyncs {s['resyncs']}, reconnects {s['reconnects']}", flush=True)
    return EXIT_OK
