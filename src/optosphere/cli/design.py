"""``optosphere design``: place N sensors on a sphere for the least attitude drift, under constraints."""

from __future__ import annotations

import math

from ..errors import InputError
from ._common import EXIT_OK, Progress, add_out, add_verbosity, check_output, count, positive, seed


def add_parser(sub):
    d = sub.add_parser(
        "design", help="place sensors for the least attitude random walk (A-optimal), under constraints",
        description="Find positions of --sensors sensors on a sphere of --radius that minimise the trace of the "
                    "increment covariance (the attitude random walk) while every leave-one-out subset stays "
                    "observable with a margin (so the fault monitor can isolate a sensor), inside the allowed "
                    "zones and at least --min-spacing-deg apart. Writes the layout file and prints the design "
                    "beside the paper's octant.")
    d.add_argument("--sensors", type=count, required=True, metavar="N", help="number of sensors (>= 3)")
    d.add_argument("--radius", type=positive, required=True, metavar="MM", help="radius of the observed points, mm")
    add_out(d, "L.toml", "layout file to write ('-' writes standard output)")
    d.add_argument("--cpi", type=positive, default=10000.0, help="sensor resolution, counts per inch (default 10000)")
    d.add_argument("--noise-mm", type=positive, default=0.0009, metavar="SIGMA",
                   help="1-sigma noise per axis per sample, mm (default 0.0009)")
    d.add_argument("--hemisphere", action="append", default=[], metavar="AXIS",
                   help="allow only the hemisphere about AXIS (+z, -x, or x,y,z); repeatable")
    d.add_argument("--band", action="append", default=[], metavar="LO:HI[@AXIS]",
                   help="allow only latitudes LO..HI deg about AXIS (default z); repeatable; write --band=-30:30 for a negative LO")
    d.add_argument("--keep-out", action="append", default=[], metavar="AXIS@DEG",
                   help="forbid a cone of half-angle DEG about AXIS (a mount); repeatable")
    d.add_argument("--min-spacing-deg", type=float, default=0.0, metavar="DEG",
                   help="smallest angle between two sensors, deg (default 0)")
    d.add_argument("--loo-margin", type=float, default=0.5, metavar="F",
                   help="every leave-one-out subset keeps at least F of the ideal smallest information (default 0.5)")
    d.add_argument("--spin-deg", "--roll-deg", dest="spin_deg", type=float, default=0.0, metavar="DEG",
                   help="turn of every sensor about its optical axis from the default axes, as the layout key "
                        "spin_deg (does not change the information; for the mount); --roll-deg is the old name")
    d.add_argument("--rate-hz", type=positive, default=50.0, metavar="HZ",
                   help="read rate the random walk is quoted at (default 50, the paper's 20 ms)")
    d.add_argument("--starts", type=count, default=12, help="random starts of the optimiser (default 12)")
    d.add_argument("--seed", type=seed, default=0, help="seed of the starts (default 0)")
    add_verbosity(d)
    return d


def run(a) -> int:
    from ..estimation.monitor import redundancy
    from ..estimation.predict import SECONDS_PER_HOUR
    from ..geometry.design import DesignConstraints, design_layout, layout_figures, zones_from_text
    from ..geometry.layout import Layout

    prog = Progress.from_args(a)
    check_output(a.out, kind="layout", force=a.force)
    if not 0 <= a.min_spacing_deg < 180:
        raise InputError(f"--min-spacing-deg must be in [0, 180), got {a.min_spacing_deg:g}")
    if not 0 <= a.loo_margin < 1:
        raise InputError(f"--loo-margin must be in [0, 1), got {a.loo_margin:g}")
    cons = DesignConstraints(zones_from_text(a.band, a.hemisphere, a.keep_out), a.min_spacing_deg, a.loo_margin)
    with prog.stage(f"designing {a.sensors} sensors ({a.starts} starts)"):
        res = design_layout(a.sensors, a.radius, cpi=a.cpi, noise_mm=a.noise_mm, constraints=cons,
                            roll_deg=a.spin_deg, starts=a.starts, seed=a.seed)
    if not res.feasible:
        raise InputError("no start met every constraint (" + "; ".join(cons.describe()) + "): loosen them, or "
                         "try more --starts or more --sensors")
    res.layout.to_toml(a.out)
    octant = Layout.octant(a.radius, cpi=a.cpi, noise_mm=a.noise_mm)
    fo = layout_figures(octant)

    def arw(trq):  # axis-average random walk, deg/sqrt(h): sqrt(tr Q / 3 / dt)
        return math.degrees(math.sqrt(trq / 3.0 * a.rate_hz)) * math.sqrt(SECONDS_PER_HOUR)

    iso_d = redundancy(res.layout).can_isolate
    iso_o = redundancy(octant).can_isolate
    lines = [
        f"# {a.sensors} sensors on r = {a.radius:g} mm; constraints: " + "; ".join(cons.describe()),
        f"{'figure':<44} {'design':>12} {'octant (8)':>12}",
        f"{'trace of the increment covariance, rad^2':<44} {res.trace_q_rad2:>12.4e} {fo['trace_q_rad2']:>12.4e}",
        f"{f'random walk at {a.rate_hz:g} Hz, deg/sqrt(h)':<44} {arw(res.trace_q_rad2):>12.4g} {arw(fo['trace_q_rad2']):>12.4g}",
        f"{'worst leave-one-out information ratio':<44} {res.loo_ratio:>12.4f} {fo['loo_ratio']:>12.4f}",
        f"{'smallest spacing, deg':<44} {res.min_spacing_deg:>12.2f} {fo['min_spacing_deg']:>12.2f}",
        f"{'can isolate a faulty sensor':<44} {'yes' if iso_d else 'no':>12} {'yes' if iso_o else 'no':>12}",
    ]
    prog.result("\n".join(lines))  # the table: stdout (stderr when the layout goes to stdout)
    ratio = res.trace_q_rad2 / fo["trace_q_rad2"]
    prog.say(f"{a.sensors} sensors -> {a.out}; random walk {math.sqrt(ratio):.4f} x the octant's "
             f"({res.feasible_starts} of {res.starts} starts met every constraint)")
    return EXIT_OK
