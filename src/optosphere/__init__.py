"""optosphere: attitude of a sphere's shell from optical displacement sensors.

Raw counts from N optical (mouse-type) sensors on a sphere -> the shell's attitude, its
uncertainty, and the sensors' installation errors.  The subpackages follow the data flow:
:mod:`.io` (files) -> :mod:`.geometry` (layouts) -> :mod:`.estimation` / :mod:`.calibration`
-> :mod:`.reports`, with :mod:`.simulation` as the instrument's stand-in and :mod:`.cli` on top
(``docs/architecture.md``).  Conventions: ``docs/conventions.md``; method:
Liu, Cai, Bai, "Misalignment Angle Identification Method of Photoelectric Sensor for
Floated Inertial Platform".

>>> import optosphere as osp
>>> layout = osp.Layout.octant(radius_mm=100.0)
>>> sim = osp.simulate(layout, duration_s=1.0, seed=1)
>>> track = osp.estimate(sim.log, layout)
>>> track.quat.shape
(50, 4)
"""

from .calibration import CalibrationResult, calibrate, calibrate_report, rls_update_batch
from .errors import InputError
from .estimation import Estimator, IncrementSolver, MonitorConfig, Prediction, Track, estimate, predict
from .geometry import Layout
from .io import Log, read_attitude, read_log
from .reports.compare import Comparison, compare
from .simulation import Fault, Simulation, simulate

__version__ = "0.1.0"

__all__ = [
    "CalibrationResult",
    "Comparison",
    "Estimator",
    "InputError",
    "IncrementSolver",
    "Layout",
    "Fault",
    "Log",
    "MonitorConfig",
    "Simulation",
    "Track",
    "calibrate",
    "calibrate_report",
    "compare",
    "estimate",
    "predict",
    "Prediction",
    "read_attitude",
    "read_log",
    "simulate",
    "rls_update_batch",
    "__version__",
]
