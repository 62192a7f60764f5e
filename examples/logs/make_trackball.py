"""How ``trackball.csv`` and ``trackball-truth.csv`` were made (run from the repository root).

A simulated trackball rig, written the way a logger on a microcontroller writes: four 1600 CPI
sensors looking at a ball of radius 50 mm, 500 Hz for 6 s, whole counts (the sensors keep their
sub-count remainder), surface quality, sensor ``sw`` losing tracking (zeros) from 3.0 s to 3.5 s,
a comment line and CRLF line ends.  The sensors are mounted turned about their optical axes by
the angles below, which ``trackball-layout.toml`` (the rig as designed) does not know.

    python examples/logs/make_trackball.py

(It rewrites ``trackball.csv`` byte for byte as shipped, with this version of the simulator.)
"""

from pathlib import Path

import numpy as np

import optosphere as osp
from optosphere.io._csv import write_csv
from optosphere.io.attitude import ATTITUDE_COLUMNS
from optosphere.simulation.faults import parse_fault

HERE = Path(__file__).resolve().parent
#: The true mounting turns of east, north, sw, top, degrees (examples/logs/README.md).
TRUE_MISALIGNMENT_DEG = [1.5, -2.0, 0.7, 3.0]


def main() -> None:
    design = osp.Layout.from_toml(HERE / "trackball-layout.toml")
    # The sensors' own noise, 0.004 mm per axis per sample; with the rounding to whole counts
    # (1/6 count^2) the readings have the layout's noise_mm, 0.0076 mm.
    truth = design.with_errors(misalignment_deg=TRUE_MISALIGNMENT_DEG, noise_mm=np.full(design.n_sensors, 0.004))
    sim = osp.simulate(design, truth_layout=truth, duration_s=6.0, dt_s=0.002, seed=11, motion_kind="smooth",
                       rate_dps=60.0, rounding=True, faults=(parse_fault("zero:sw:3.0:0.5"),))
    tmp = HERE / "trackball.tmp.csv"
    sim.log.write_csv(tmp)
    text = tmp.read_text()
    tmp.unlink()
    # As the logger writes it: a comment line first, CRLF line ends.
    text = "# logger fw 2.1, 500 Hz, PMW3360 x4 (sim: optosphere, seed 11)\n" + text
    (HERE / "trackball.csv").write_bytes(text.replace("\n", "\r\n").encode("ascii"))
    # The true attitude (docs/conventions.md §3.3) to 1e-10 in q and 1e-7 deg: far below the errors
    # it is there to check (~0.1 deg), and a third of the full-precision file's size.
    write_csv(HERE / "trackball-truth.csv", list(ATTITUDE_COLUMNS), np.hstack([sim.t[:, None], sim.quat, sim.euler_deg]),
              [3] + [10] * 4 + [7] * 3)


if __name__ == "__main__":
    main()
