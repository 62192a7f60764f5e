"""``optosphere emulate``: an instrument emulator streaming link frames over TCP or a pty."""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

from ..errors import InputError
from ._common import EXIT_OK, Progress, add_out, add_verbosity, load_layout, positive, seed


def add_parser(sub):
    e = sub.add_parser(
        "emulate", help="stream a simulated run as an instrument would (link protocol), with link faults",
        description="Stream a simulated run as link frames (docs/link.md), in real time or as fast as the reader "
                    "takes them. The run is a folder written by `optosphere simulate` (--run: any layout, motion, "
                    "installation errors and sensor faults it offers), or the default octant run. Prints where to "
                    "connect (a pyserial URL or port) on stdout, then streams. With --out, writes the instrument's "
                    "log (what a perfect link delivers: log.csv), its truth, layout and the link faults injected.")
    where = e.add_mutually_exclusive_group(required=True)
    where.add_argument("--listen", metavar="tcp://HOST:PORT", help="serve one client at a time over TCP (PORT 0: any)")
    where.add_argument("--pty", nargs="?", const="", metavar="PATH",
                       help="a pseudo-terminal behind the symlink PATH (default: a new name in the temp folder)")
    e.add_argument("--run", metavar="DIR", help="a folder of `optosphere simulate` (layout.toml, log.csv)")
    e.add_argument("--duration", type=positive, default=10.0, metavar="S", help="without --run: length, s (default 10)")
    e.add_argument("--dt", type=positive, default=0.02, metavar="S", help="without --run: interval, s (default 0.02)")
    e.add_argument("--layout", metavar="L.toml", help="without --run: the instrument (default octant)")
    e.add_argument("--seed", type=seed, default=0, help="seed of the run and of the link faults (default 0)")
    e.add_argument("--fast", action="store_true", help="as fast as the reader takes it (default: real time)")
    add_out(e, "DIR", "write the instrument's log.csv, truth.csv, layout.toml, link-faults.csv", required=False)
    e.add_argument("--header-every", type=int, default=None, metavar="N", help="data frames between headers (default 1 s)")
    e.add_argument("--drop", type=float, default=0.0, metavar="P", help="probability a frame is dropped")
    e.add_argument("--flip", type=float, default=0.0, metavar="P", help="probability of 1-3 flipped bits in a frame")
    e.add_argument("--garbage", type=float, default=0.0, metavar="P", help="probability of random bytes before a frame")
    e.add_argument("--truncate", type=float, default=0.0, metavar="P", help="probability a frame is cut short")
    e.add_argument("--disconnect-every", type=float, default=0.0, metavar="S",
                   help="drop the link every S s of sensor time (TCP: close; pty: replace the pty)")
    e.add_argument("--down-frames", type=int, default=10, metavar="K", help="frames measured while the link is down")
    add_verbosity(e)
    return e


def _run_source(a):
    from ..geometry.layout import Layout
    from ..io.log import read_log
    from ..simulation import simulate

    if a.run:
        d = Path(a.run)
        layout = load_layout(d / "layout.toml")
        log_path = d / "log.csv" if (d / "log.csv").exists() else d / "log.csv.gz"
        return layout, read_log(log_path, layout), d / "truth.csv" if (d / "truth.csv").exists() else None, None
    layout = load_layout(a.layout) if a.layout else Layout.octant()
    sim = simulate(layout, duration_s=a.duration, dt_s=a.dt, seed=a.seed, rounding=True)
    return sim.layout, sim.log, None, sim


def run(a) -> int:
    from ..io._csv import atomic_write_text
    from ..io.attitude import write_attitude
    from ..simulation.emulator import Emulator, LinkFaults, PtyLink, TcpLink

    prog = Progress.from_args(a, stdout_taken=False)
    try:
        faults = LinkFaults(a.drop, a.flip, a.garbage, a.truncate, a.disconnect_every, a.down_frames, a.seed)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    if a.listen is not None:
        url = a.listen
        if not url.startswith("tcp://") or ":" not in url[6:]:
            raise InputError(f"--listen takes tcp://HOST:PORT, got {url!r}")
        host, _, port = url[6:].rpartition(":")
        try:
            port = int(port)
        except ValueError:
            raise InputError(f"--listen: {port!r} is not a port number") from None
    layout, log, truth_path, sim = _run_source(a)
    emu = Emulator(log, layout, faults, header_every=a.header_every)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        layout.to_toml(out / "layout.toml")
        emu.instrument_log.write_csv(out / "log.csv")
        if sim is not None:
            write_attitude(out / "truth.csv", sim.t, sim.quat, sim.euler_deg)
        elif truth_path is not None:
            atomic_write_text(out / "truth.csv", truth_path.read_text())
    if a.listen is not None:
        try:
            link = TcpLink(host or "127.0.0.1", port)
        except OSError as exc:
            raise InputError(f"cannot listen on {url}: {exc.strerror or exc}") from None
        where = link.url
    else:
        path = a.pty or str(Path(tempfile.gettempdir()) / f"optosphere-emulator-{__import__('os').getpid()}")
        link = PtyLink(path)
        where = str(link.path)
    print(where, flush=True)
    prog.say(f"emulating {len(emu)} frames of {layout.n_sensors} sensors at {emu.rate_mhz / 1000:g} Hz on {where}")
    try:
        emu.stream(link, realtime=not a.fast)
        link.finish()
    except KeyboardInterrupt:
        link.close()
        prog.say("optosphere emulate: interrupted")
    finally:
        if a.out:
            text = "seq,kind\n" + "".join(f"{s},{k}\n" for s, k in sorted(emu.fault_log))
            atomic_write_text(Path(a.out) / "link-faults.csv", text)
    prog.say(f"sent {emu.sent} frames; {len(emu.fault_log)} link fault(s) injected")
    sys.stdout.flush()
    return EXIT_OK
