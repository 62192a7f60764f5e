"""Design studies: Monte Carlo sweeps over design points, on Dask or in this process.

A study file (TOML) names the design points, a grid or a list over the parameters of
:data:`PARAMS` (anything ``simulate`` takes), and the number of seeds.  For every design
point the study simulates ``seeds`` runs, estimates each with the C core, and reports:

* the attitude error angle (the rotation between estimate and truth) over the seeds at the
  chosen times: median, 95th percentile, maximum, and the per-axis 1-sigma
  ``sqrt(mean |eps|^2 / 3)`` beside :func:`~optosphere.estimation.predict.predict`'s;
* the random-walk coefficient, deg/sqrt(h): ``mean |eps(t)|^2 = 3 D t`` fitted through the
  origin over the chosen times, ``ARW = sqrt(D)`` (and predicted);
* with ``calibration_s > 0`` (default with installation errors): the misalignment error of the
  calibration with a reference (the true attitude) and without one, rms over seeds and
  sensors, beside the predicted 1-sigma;
* with faults: the monitor's alarm rate in fault-free rows, the fraction of faulty sensor-rows
  it excluded (isolation) and of healthy sensor-rows it excluded wrongly.

The motions are the fixed-axis ``paper``, ``smooth``, ``spin`` and the continuous ``coning``,
``vibration``, ``manoeuvre`` (``cone_hz``, ``cone_deg``), all streamed
(:mod:`optosphere.simulation.stream`); the estimator's ``motion_model`` is the one that
matches the motion unless the point says otherwise (a sweep of it shows what the coning
correction buys).  Every task runs on one thread (the estimator's ``threads=1``): the
parallelism of a study is its tasks, one worker process per core.

Work is cut into chunks of (design point, block of seeds).  Every run draws its random
numbers from ``SeedSequence(study seed, spawn_key=(point key, seed index))``, the point key a
CRC of the point's resolved parameters, so a result does not depend on the number of
workers, the order they finish in, or the block size.  Runs are simulated and estimated
``chunk_rows`` at a time (:class:`~optosphere.simulation.stream.SimStream` and the streaming
:class:`~optosphere.estimation.Estimator`), so no task holds more than ~100 MB.  The true
attitude is the chain of the exact increments, taken on the C core from the noise-free
counts of the as-built layout (8 times faster than NumPy's chain; the two agree to 1e-10 deg
over 200 000 rows, ``tests/test_study.py``).  Each
finished chunk is kept in ``DIR/chunks/``; a study that is run again into the same ``DIR``
computes only what is missing.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import sys
import time
import tomllib
import zlib
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Callable

import numpy as np

from ..errors import InputError
from ..geometry.layout import Layout
from ..geometry.rotation import quat_conjugate, quat_multiply
from ..io._csv import _atomic_write, atomic_write_text

__all__ = ["PARAMS", "Study", "load_study", "run_study", "run_block", "StudyResult", "resolve_layout",
           "TABLE_COLUMNS", "make_client"]

#: The truth of the fixed-axis motions (paper, smooth, spin: simulation/stream.py) is the chain
#: of their exact increments, the paper's model (docs/motion.md); the continuous motions give
#: their attitude in closed form.
STREAM_MODEL = "fixed-axis"
#: The estimator's motion model of a point: ``auto`` takes the one that matches the motion
#: (``fixed-axis`` for paper, smooth, spin; ``continuous`` for coning, vibration, manoeuvre).
_MOTION_MODELS = ("auto", "continuous", "fixed-axis")

#: The parameters of a design point, with their defaults (the paper's Section 4.1 set-up).
PARAMS: dict[str, object] = {
    "layout": "octant",          # "octant", "design" (A-optimal for `sensors`), or a layout file
    "sensors": 8,                # with layout = "design"
    "radius_mm": 100.0,
    "cpi": 10000.0,
    "noise_mm": 0.0009,          # 1-sigma per axis per sample
    "rate_hz": 50.0,             # read rate (dt = 1 / rate_hz)
    "duration_s": 100.0,
    "motion": "paper",           # paper, smooth, spin (fixed-axis); coning, vibration, manoeuvre (continuous)
    "max_step_deg": 0.573,       # paper motion: largest turn per sample
    "rate_dps": 10.0,            # smooth / spin motion
    "cone_hz": 1.0,              # coning: cone frequency; vibration: band 1 .. 10 cone_hz; manoeuvre: its cone
    "cone_deg": 1.0,             # coning, manoeuvre: half-angle; vibration: RMS per axis (as simulate)
    "motion_model": "auto",      # the estimator's: auto (matches the motion), continuous, fixed-axis
    "misalignment_spread_deg": 0.0,  # 1-sigma of each sensor's true misalignment
    "scale_spread": 0.0,         # 1-sigma of each scale factor about 1
    "faults": [],                # "KIND:SENSOR:START:DURATION[:PARAM]" (as simulate --fault)
    "calibration_s": None,       # calibrate on the first seconds; None: 100 s with installation errors, else 0
    "estimator_layout": "design",  # design, truth, reference-calibrated, self-calibrated
    "monitor": None,             # fault monitor in the estimator; None: on with faults
}
_ESTIMATOR_LAYOUTS = ("design", "truth", "reference-calibrated", "self-calibrated")
#: Columns of the result table, in order (after them, one column per swept parameter).
TABLE_COLUMNS = ("point", "label", "statistic", "t_s", "value", "predicted", "unit", "seeds")
#: Rough memory per row of a run chunk, bytes per sensor and fixed (counts, truth, track, errors).
_BYTES_PER_ROW_SENSOR, _BYTES_PER_ROW = 64, 400
#: What one task may hold, bytes.
TASK_MEMORY = 100e6
#: Bytes of a chunk's counts array (rows x sensors x 2 x 8) by default: 16 384 rows of 8 sensors.
CHUNK_COUNTS_BYTES = 2**21
#: Most rows of calibration data kept (it is held whole).
MAX_CALIBRATION_ROWS = 200_000


@dataclass
class Study:
    """A parsed study file."""

    name: str
    seeds: int
    seed: int
    points: list          # list of dicts: the resolved parameters of each design point
    labels: list
    swept: list           # names of the parameters that vary between points
    times_s: list | None
    seeds_per_chunk: int | None
    chunk_rows: int | None
    point_seeds: list = field(default_factory=list)   # runs of each point (a [[point]] may set its own)
    source: str | None = None
    base_dir: Path = field(default_factory=Path)


def _check_param(key, value, where, path):
    if key not in PARAMS:
        raise InputError(f"{where}: unknown parameter {key!r} (one of {', '.join(PARAMS)})", path=path, field=key)
    default = PARAMS[key]
    if key == "faults":
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise InputError(f"{where}: faults must be a list of strings like \"stuck:s3:20:5\"", path=path, field=key)
    elif key in ("layout", "motion", "estimator_layout", "motion_model"):
        if not isinstance(value, str):
            raise InputError(f"{where}: {key} must be a string", path=path, field=key)
        if key == "motion_model" and value not in _MOTION_MODELS:
            raise InputError(f"{where}: motion_model must be one of {', '.join(_MOTION_MODELS)}", path=path, field=key)
        if key == "estimator_layout" and value not in _ESTIMATOR_LAYOUTS:
            raise InputError(f"{where}: estimator_layout must be one of {', '.join(_ESTIMATOR_LAYOUTS)}", path=path, field=key)
        if key == "motion":
            from ..simulation.stream import STREAM_MOTIONS as MOTIONS  # the motions a stream draws
            if value not in MOTIONS:
                raise InputError(f"{where}: motion must be one of {', '.join(MOTIONS)}", path=path, field=key)
    elif key == "monitor":
        if not isinstance(value, bool):
            raise InputError(f"{where}: monitor must be true or false", path=path, field=key)
    else:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise InputError(f"{where}: {key} must be a number, got {value!r}", path=path, field=key)
        if key == "sensors" and (int(value) != value or value < 3):
            raise InputError(f"{where}: sensors must be a whole number >= 3", path=path, field=key)
        positive = key in ("radius_mm", "cpi", "noise_mm", "rate_hz", "duration_s", "max_step_deg", "rate_dps",
                           "cone_hz")
        if positive and value <= 0:
            raise InputError(f"{where}: {key} must be positive, got {value!r}", path=path, field=key)
        if not positive and value < 0:
            raise InputError(f"{where}: {key} must be >= 0, got {value!r}", path=path, field=key)
        if isinstance(default, int) and not isinstance(default, bool):
            value = int(value)
        else:
            value = float(value)
    return value


def load_study(path: str | os.PathLike) -> Study:
    """Read a study file.

    Layout::

        [study]
        name = "radius"        # optional
        seeds = 200            # runs per design point
        seed = 1               # the study's seed
        times_s = [1, 10, 100] # optional: times of the error statistics (default 20 log-spaced)
        seeds_per_chunk = 50   # optional: seeds per task (default: ~500 000 rows per task)
        chunk_rows = 16384     # optional: rows simulated and estimated at a time (default: 2 MB of counts)

        [base]                 # optional: parameters shared by every point (else the defaults)
        duration_s = 100

        [grid]                 # every combination of these values
        radius_mm = [50, 100, 200]
        # motion = "coning"; cone_hz = [1, 4, 16]; motion_model = ["continuous", "fixed-axis"]

        [[point]]              # and/or a list of points (each on top of [base])
        label = "six sensors"
        layout = "design"
        sensors = 6
        seeds = 50             # a point may have its own number of runs
    """
    path = Path(path)
    try:
        doc = tomllib.loads(path.read_bytes().decode("utf-8-sig"))
    except FileNotFoundError:
        raise InputError("no such study file", path=path) from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read the study file: {exc}", path=path) from None
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"not valid TOML: {exc}", path=path) from None
    src = str(path)
    for k in doc:
        if k not in ("study", "base", "grid", "point"):
            raise InputError(f"unknown table {k!r} (expected study, base, grid, point)", path=src, field=k)
    head = doc.get("study", {})
    if not isinstance(head, dict):
        raise InputError("[study] must be a table", path=src, field="study")
    for k in head:
        if k not in ("name", "seeds", "seed", "times_s", "seeds_per_chunk", "chunk_rows"):
            raise InputError(f"[study]: unknown key {k!r}", path=src, field=k)

    def whole(key, default, lo):
        v = head.get(key, default)
        if v is None:
            return None
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise InputError(f"[study]: {key} must be a whole number >= {lo}", path=src, field=key)
        return v

    seeds = whole("seeds", 100, 1)
    seed = whole("seed", 0, 0)
    spc = whole("seeds_per_chunk", None, 1)
    chunk_rows = whole("chunk_rows", None, 1)
    times = head.get("times_s")
    if times is not None:
        if (not isinstance(times, list) or not times
                or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0 for v in times)):
            raise InputError("[study]: times_s must be a list of positive numbers", path=src, field="times_s")
        times = sorted(float(v) for v in times)
    base = dict(PARAMS)
    for k, v in doc.get("base", {}).items():
        base[k] = _check_param(k, v, "[base]", src)
    grid = doc.get("grid", {})
    for k, v in grid.items():
        if not isinstance(v, list) or not v:
            raise InputError(f"[grid]: {k} must be a non-empty list of values", path=src, field=k)
        grid[k] = [_check_param(k, e, "[grid]", src) for e in v]
    listed = doc.get("point", [])
    if not isinstance(listed, list):
        raise InputError("point must be an array of tables ([[point]])", path=src, field="point")
    points, labels, point_seeds = [], [], []
    if grid or not listed:
        keys = list(grid)
        for combo in itertools.product(*(grid[k] for k in keys)):
            p = dict(base)
            p.update(zip(keys, combo))
            points.append(p)
            labels.append(", ".join(f"{k}={_fmt(v)}" for k, v in zip(keys, combo)) or "base")
            point_seeds.append(seeds)
    for j, entry in enumerate(listed, start=1):
        if not isinstance(entry, dict):
            raise InputError(f"point[{j}] is not a table", path=src, field="point")
        p = dict(base)
        label = entry.get("label")
        n_seeds = entry.get("seeds", seeds)
        if isinstance(n_seeds, bool) or not isinstance(n_seeds, int) or n_seeds < 1:
            raise InputError(f"point[{j}]: seeds must be a whole number >= 1", path=src, field="seeds")
        for k, v in entry.items():
            if k not in ("label", "seeds"):
                p[k] = _check_param(k, v, f"point[{j}]", src)
        points.append(p)
        point_seeds.append(n_seeds)
        labels.append(str(label) if label is not None else
                      ", ".join(f"{k}={_fmt(v)}" for k, v in entry.items() if k not in ("label", "seeds"))
                      or f"point {j}")
    swept = [k for k in PARAMS if len({json.dumps(p[k]) for p in points}) > 1]
    for p in points:
        _fill_defaults(p)
    name = head.get("name") if isinstance(head.get("name"), str) else path.stem
    return Study(name, seeds, seed, points, labels, swept, times, spc, chunk_rows, point_seeds, src, path.parent)


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, list):
        return "+".join(v) or "none"
    return str(v)


def _fill_defaults(p: dict) -> None:
    if p["calibration_s"] is None:
        errors = p["misalignment_spread_deg"] > 0 or p["scale_spread"] > 0
        p["calibration_s"] = min(100.0, p["duration_s"]) if errors else 0.0
    else:
        p["calibration_s"] = float(p["calibration_s"])
    if p["monitor"] is None:
        p["monitor"] = bool(p["faults"])
    if p["estimator_layout"].endswith("calibrated") and p["calibration_s"] <= 0:
        raise InputError(f"estimator_layout = {p['estimator_layout']!r} needs calibration_s > 0")


# ---------------------------------------------------------------------------------- layouts
@lru_cache(maxsize=64)
def _designed(n: int, radius_mm: float, cpi: float, noise_mm: float) -> str:
    from ..geometry.design import design_layout

    return design_layout(n, radius_mm, cpi=cpi, noise_mm=noise_mm, starts=6, seed=0).layout.to_toml()


def resolve_layout(p: dict, base_dir: Path = Path(".")) -> Layout:
    """The designed layout of a design point (its TOML text is what tasks receive)."""
    kind = p["layout"]
    if kind == "octant":
        return Layout.octant(p["radius_mm"], cpi=p["cpi"], noise_mm=p["noise_mm"])
    if kind == "design":
        text = _designed(int(p["sensors"]), float(p["radius_mm"]), float(p["cpi"]), float(p["noise_mm"]))
        return Layout.from_dict(tomllib.loads(text))
    path = Path(kind)
    if not path.is_absolute():
        path = base_dir / path
    lay = Layout.from_toml(path)
    # A file fixes the geometry; the point's resolution and noise replace the file's.
    n = lay.n_sensors
    return Layout(lay.names, lay.position_mm, lay.x_axis, lay.y_axis, np.full(n, p["cpi"] / 25.4),
                  noise_mm=np.full(n, p["noise_mm"]), misalignment_deg=lay.misalignment_deg, scale=lay.scale,
                  name=lay.name, radius_mm=lay.radius_mm)


def _point_key(p: dict, layout_toml: str) -> int:
    """CRC-32 of the point's resolved parameters and layout: its part of every run's seed.

    The cone parameters of a fixed-axis motion and an ``auto`` motion model change nothing
    in the run and are left out (the keys, so the runs, of studies written before they
    existed stay the same)."""
    from ..simulation.stream import FIXED_AXIS_STREAM_MOTIONS

    unused = {"layout"}
    if p["motion"] in FIXED_AXIS_STREAM_MOTIONS:
        unused |= {"cone_hz", "cone_deg"}
    if p.get("motion_model") == "auto":
        unused.add("motion_model")
    q = {k: v for k, v in p.items() if k not in unused}
    text = json.dumps(q, sort_keys=True) + layout_toml
    return zlib.crc32(text.encode())


# ---------------------------------------------------------------------------------- one task
def _error_angle_deg(q_est: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Angle of the rotation from the true attitude to the estimate, deg, (n,)."""
    d = quat_multiply(q_est, quat_conjugate(q_true))
    return np.degrees(2.0 * np.arctan2(np.linalg.norm(d[:, 1:], axis=1), np.abs(d[:, 0])))


def run_block(p: dict, layout_toml: str, seed_indices, study_seed: int, record_rows, chunk_rows: int) -> dict:
    """Simulate and estimate the runs ``seed_indices`` of one design point.

    A pure function of its arguments (the task of a study).

    Returns
    -------
    dict of arrays: ``seed`` (S,), ``err_deg`` (S, T) error angle at ``record_rows``;
    ``rows`` (S,) rows processed; with calibration ``cal_ref_err_deg``, ``cal_self_err_deg``,
    ``cal_ref_sigma_deg``, ``cal_self_sigma_deg`` (S, N); with monitoring ``mon`` (S, 6):
    fault-free rows, their alarms, faulty sensor-rows, their exclusions, sensor-rows of the
    sensors no fault touches, their exclusions.
    """
    from ..calibration.calibrate import calibrate_report
    from ..estimation import Estimator, MonitorConfig
    from ..estimation.track import FLAG_ALARM
    from ..io.log import Log
    from ..simulation.faults import parse_fault
    from ..simulation.stream import SimStream

    import warnings

    design = Layout.from_dict(tomllib.loads(layout_toml))
    N = design.n_sensors
    dt = 1.0 / p["rate_hz"]
    n_rows = max(1, int(round(p["duration_s"] * p["rate_hz"])))
    record_rows = np.asarray(record_rows, dtype=np.int64)
    faults = tuple(parse_fault(f) for f in p["faults"])
    for f in faults:
        f.sensor_indices(design.names)
    healthy = np.ones(N, bool)          # sensors no fault ever touches
    for f in faults:
        healthy[f.sensor_indices(design.names)] = False
    key = _point_key(p, layout_toml)
    n_cal = min(int(round(p["calibration_s"] * p["rate_hz"])), n_rows, MAX_CALIBRATION_ROWS)
    model = "full" if p["scale_spread"] > 0 else "misalignment"
    out: dict[str, list] = {k: [] for k in ("seed", "err_deg", "rows", "cal_ref_err_deg", "cal_self_err_deg",
                                             "cal_ref_sigma_deg", "cal_self_sigma_deg", "mon")}
    for s in seed_indices:
        ss = np.random.SeedSequence(study_seed, spawn_key=(key, int(s)))
        r_inst, r_mot, r_noise = (np.random.default_rng(c) for c in ss.spawn(3))
        mis = r_inst.normal(0.0, p["misalignment_spread_deg"], N) if p["misalignment_spread_deg"] > 0 else None
        scale = 1.0 + r_inst.normal(0.0, p["scale_spread"], (N, 2)) if p["scale_spread"] > 0 else None
        truth = design.with_errors(misalignment_deg=mis, scale=scale)
        stream = SimStream(truth, n_rows, dt, r_mot, r_noise, motion_kind=p["motion"],
                           max_step_deg=p["max_step_deg"], rate_dps=p["rate_dps"], cone_hz=p["cone_hz"],
                           cone_deg=p["cone_deg"], duration_s=p["duration_s"], faults=faults)
        model_m = stream.motion_model if p["motion_model"] == "auto" else p["motion_model"]
        # The truth: a fixed-axis motion's chained on the C core from the noise-free counts
        # of the as-built layout (threads=1: see `est` below); a continuous one's from the stream.
        truth_est = (Estimator(truth, uncertainty=False, motion_model=STREAM_MODEL, threads=1)
                     if stream.motion is None else None)

        def truth_quat(chunk):
            return chunk[4] if truth_est is None else truth_est.batch(chunk[5], None, euler=False).quat

        pending = []
        est_layout = design if p["estimator_layout"] == "design" else truth
        if n_cal > 0:
            got = 0
            while got < n_cal:
                pending.append(stream.next(chunk_rows, chain=False))
                got += len(pending[-1][0])
            # The truth of the calibration rows, now; `truth_est` carries on from there.
            pending = [(*c[:4], truth_quat(c)) for c in pending]
            t = np.concatenate([c[0] for c in pending])[:n_cal]
            counts = np.concatenate([c[1] for c in pending])[:n_cal]
            sq = None if pending[0][2] is None else np.concatenate([c[2] for c in pending])[:n_cal]
            quat = np.concatenate([c[4] for c in pending])[:n_cal]
            log = Log(t, counts, sq, design.names)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                ref = calibrate_report(log, design, (t, quat), model=model, motion_model=model_m)
                slf = calibrate_report(log, design, None, model=model)
            out["cal_ref_err_deg"].append(ref.misalignment_deg - truth.misalignment_deg)
            out["cal_self_err_deg"].append(slf.misalignment_deg - truth.misalignment_deg)
            out["cal_ref_sigma_deg"].append(ref.sigma_misalignment_deg)
            out["cal_self_sigma_deg"].append(slf.sigma_misalignment_deg)
            if p["estimator_layout"] == "reference-calibrated":
                est_layout = ref.layout
            elif p["estimator_layout"] == "self-calibrated":
                est_layout = slf.layout
        monitor = MonitorConfig() if p["monitor"] else False
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            # One thread: a study's parallelism is its tasks (one worker process per core);
            # threads inside a task would oversubscribe the cores, and the threaded batch's
            # attitude differs from the sequential loop's in the last bits, so the results
            # would depend on where a task ran.
            est = Estimator(est_layout, uncertainty=False, monitor=monitor, motion_model=model_m, threads=1)
        err = np.full(len(record_rows), np.nan)
        mon = np.zeros(6)
        done = 0
        while done < n_rows:
            if pending:
                t, counts, sq, hit, quat = pending.pop(0)
            else:
                chunk = stream.next(chunk_rows, chain=False)
                t, counts, sq, hit = chunk[:4]
                quat = truth_quat(chunk)
            track = est.batch(counts, t, euler=False, squal=sq)
            k = len(t)
            sel = (record_rows >= done) & (record_rows < done + k)
            if sel.any():
                rows = record_rows[sel] - done
                err[sel] = _error_angle_deg(track.quat[rows], quat[rows])
            if monitor is not False:
                excl = ((track.excluded[:, None] >> np.arange(N)) & 1).astype(bool)
                hit = np.zeros((k, N), bool) if hit is None else hit
                free = ~hit.any(axis=1)
                mon += [free.sum(), ((track.flags & FLAG_ALARM) != 0)[free].sum(), hit.sum(),
                        (excl & hit).sum(), k * healthy.sum(), excl[:, healthy].sum()]
            done += k
        out["seed"].append(int(s))
        out["err_deg"].append(err)
        out["rows"].append(n_rows)
        if monitor is not False:
            out["mon"].append(mon)
    return {k: np.array(v) for k, v in out.items() if len(v)}


# ---------------------------------------------------------------------------------- the runner
@dataclass
class _Chunk:
    point: int
    block: int
    seeds: list

    @property
    def name(self) -> str:
        return f"p{self.point:04d}-b{self.block:05d}.npz"


@dataclass
class StudyResult:
    """What :func:`run_study` produced."""

    study: Study
    table: dict                      # column name -> list (TABLE_COLUMNS + swept parameters)
    per_point: list                  # per point: dict of aggregated arrays
    chunks: int
    computed: int                    # chunks computed in this call (the rest were on disk)
    rows: int                        # rows of all sensors simulated and estimated, whole study
    seconds: float
    files: list
    task_cpu_s: float = 0.0          # CPU time of the chunks computed now (their tasks' threads), s
    task_wall_s: float = 0.0         # their wall time, s (task_cpu_s / task_wall_s < 1: a task
                                     # waited for a core, e.g. something else ran beside it)
    computed_rows: int = 0           # rows of the chunks computed now


def _plan(study: Study) -> tuple[list, list, list, list]:
    """Per point: its layout text, record rows and times, chunk size; and the chunks."""
    layouts, records, times, chunks = [], [], [], []
    from ..simulation.faults import parse_fault

    for i, p in enumerate(study.points):
        lay = resolve_layout(p, study.base_dir)
        for text in p["faults"]:
            parse_fault(text).sensor_indices(lay.names)   # a bad fault: exit 2 before any work
        layouts.append(lay.to_toml())
        n_rows = max(1, int(round(p["duration_s"] * p["rate_hz"])))
        dt = 1.0 / p["rate_hz"]
        if study.times_s is None:
            ts = np.unique(np.round(np.geomspace(min(10 * dt, p["duration_s"]), p["duration_s"], 20) / dt))
        else:
            ts = np.unique(np.round(np.array([t for t in study.times_s if t <= p["duration_s"] + 1e-9]) / dt))
            if not len(ts) or ts[-1] != n_rows:
                ts = np.unique(np.r_[ts, n_rows])
        rows = np.clip(ts.astype(np.int64), 1, n_rows) - 1
        records.append(rows)
        times.append((rows + 1) * dt)
        n_seeds = study.point_seeds[i] if study.point_seeds else study.seeds
        spc = study.seeds_per_chunk or max(1, min(n_seeds, int(500_000 // n_rows)))
        for b, s0 in enumerate(range(0, n_seeds, spc)):
            chunks.append(_Chunk(i, b, list(range(s0, min(n_seeds, s0 + spc)))))
    return layouts, records, times, chunks


def _chunk_rows(study: Study, layout_toml: str) -> int:
    if study.chunk_rows:
        return study.chunk_rows
    n = layout_toml.count("[[sensor]]")
    # Far below TASK_MEMORY: a chunk's counts array of CHUNK_COUNTS_BYTES.  Larger chunks cost
    # more, not less: their arrays are above glibc's allocation thresholds, every chunk's are
    # mapped and page-faulted afresh (65 536 rows of 8 sensors: 10 faults per 1000 rows, 15-20 %
    # of a task's CPU in the kernel, none at 16 384), and two workers streaming through the
    # shared cache slow each other down (task CPU per row x1.16 in a 2-worker cluster at
    # 65 536 rows, x1.02 at 8192; benchmarks/bench_study.py).
    rows = CHUNK_COUNTS_BYTES // (16 * max(n, 1))
    return int(max(1024, min(TASK_MEMORY / 2 / (_BYTES_PER_ROW + _BYTES_PER_ROW_SENSOR * n), rows)))


def _manifest(study: Study, layouts, records) -> dict:
    return {"seed": study.seed, "seeds": study.point_seeds or study.seeds,
            "points": [{"params": p, "layout_crc": zlib.crc32(l.encode()), "record_rows": r.tolist(),
                        "chunk_rows": _chunk_rows(study, l)}
                       for p, l, r in zip(study.points, layouts, records)]}


def make_client(scheduler: str | None = None, workers: int | None = None):
    """A Dask client: of the cluster at ``scheduler`` (tcp://HOST:8786), or of a new local
    cluster of ``workers`` processes (default: the cores) on 127.0.0.1, one thread each.
    Returns ``(client, cluster or None)``."""
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError:
        raise InputError("Dask is not installed: pip install 'optosphere[study]' (or run with --workers 0)") from None
    if scheduler:
        return Client(scheduler, timeout="20s"), None
    import dask

    n = workers or os.cpu_count() or 1
    # Dask's workers start with MALLOC_TRIM_THRESHOLD_=65536, which turns off glibc's adaptive
    # mmap threshold: every chunk-sized array is then mapped and zeroed afresh, and a run costs
    # 1.6x the CPU it does in a plain process (measured).  The study frees its chunks itself,
    # so the workers keep glibc's default; one thread of BLAS each, as Dask does.
    env = {k: v for k, v in dask.config.get("distributed.nanny.pre-spawn-environ", {}).items()
           if k != "MALLOC_TRIM_THRESHOLD_"}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": env, **LOCAL_CLUSTER_CONFIG}):
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                               dashboard_address=None, silence_logs=40)
    return Client(cluster), cluster


#: Dask settings of the local cluster :func:`make_client` starts.  With Dask's defaults an
#: idle local cluster of 2 workers keeps 0.13 of a core busy (measured: 0.078 in the two
#: workers, 0.052 in the scheduler and nannies; 6.5 % of a 2-core machine, taken from the
#: tasks): the statistical profiler samples the task's stack every 10 ms, every process's
#: event loop ticks every 20 ms, the memory monitors run every 100 ms and the system monitor
#: every 500 ms, for a dashboard the study does not start.  With these: 0.014 of a core.
#: Memory is still watched, every second (a study task holds ~100 MB at most).
LOCAL_CLUSTER_CONFIG = {
    "distributed.worker.profile.enabled": False,
    "distributed.admin.tick.interval": "1s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.admin.system-monitor.interval": "5s",
}


class _Progress:
    """``study NAME: 12/40 chunks, 0:32 elapsed, ~1:05 left`` on stderr (one line on a terminal)."""

    def __init__(self, name: str, total: int, done: int, stream=None, quiet: bool = False):
        self.name, self.total, self.done0 = name, total, done
        self.done = done
        self.t0 = time.perf_counter()
        self.stream = stream or sys.stderr
        self.quiet = quiet
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = 0.0

    def update(self, done: int) -> None:
        self.done = done
        if self.quiet:
            return
        now = time.perf_counter()
        if not self.tty and done < self.total and now - self._last < 10.0:
            return
        self._last = now
        el = now - self.t0
        new = done - self.done0
        left = el / new * (self.total - done) if new else float("nan")
        width = 24
        bar = "#" * int(width * done / max(self.total, 1))
        msg = (f"study {self.name}: [{bar:<{width}}] {done}/{self.total} chunks, {_hms(el)} elapsed"
               + (f", ~{_hms(left)} left" if done < self.total and math.isfinite(left) else ""))
        print(msg, end="\r" if self.tty and done < self.total else "\n", file=self.stream, flush=True)


def _hms(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}:{s // 60 % 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


def run_study(study: Study, out_dir: str | os.PathLike, *, client=None, scheduler: str | None = None,
              workers: int | None = None, quiet: bool = False, on_chunk: Callable[[int, int], None] | None = None,
              figures: bool = True) -> StudyResult:
    """Run (or resume) ``study`` into ``out_dir``: chunks, table (CSV and Parquet), figures.

    Parameters
    ----------
    client : dask.distributed.Client, optional
        Run on this client's cluster.  Otherwise ``workers=0`` runs in this process, and
        anything else on :func:`make_client` (``scheduler`` or a local cluster).
    on_chunk : callable(done, total), optional
        Called after every chunk is kept on disk (a test interrupts the study from it).
    """
    out = Path(out_dir)
    chunk_dir = out / "chunks"
    chunk_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    layouts, records, times, chunks = _plan(study)
    manifest = _manifest(study, layouts, records)
    mpath = out / "study.json"
    if mpath.exists():
        try:
            old = json.loads(mpath.read_text())
        except (OSError, ValueError):
            old = None
        if old != json.loads(json.dumps(manifest)):
            if any(chunk_dir.iterdir()):
                raise InputError("holds the chunks of a different study (other points, seeds or times); "
                                 "give another --out or delete its chunks/ folder", path=out)
    atomic_write_text(mpath, json.dumps(manifest, indent=1) + "\n")
    todo = [c for c in chunks if not (chunk_dir / c.name).exists()]
    prog = _Progress(study.name, len(chunks), len(chunks) - len(todo), quiet=quiet)
    prog.update(prog.done)

    spent = [0.0, 0.0, 0]

    def keep(c: _Chunk, timed: tuple) -> None:
        res, cpu_s, wall_s = timed
        spent[0] += cpu_s
        spent[1] += wall_s
        spent[2] += int(np.sum(res["rows"]))

        def fill(f):
            np.savez(f, **res)
        _atomic_write(chunk_dir / c.name, fill)
        prog.update(prog.done + 1)
        if on_chunk is not None:
            on_chunk(prog.done, len(chunks))

    def args(c: _Chunk):
        i = c.point
        return (study.points[i], layouts[i], c.seeds, study.seed, records[i], _chunk_rows(study, layouts[i]))

    if todo:
        if client is None and workers == 0:
            for c in todo:
                keep(c, _timed_block(*args(c)))
        else:
            made = client is None
            if made:
                client, cluster = make_client(scheduler, workers)
            try:
                # Longest first, so that no long chunk is left to run alone at the end.
                todo.sort(key=lambda c: -_cost(study.points[c.point], len(c.seeds), layouts[c.point]))
                _run_on(client, todo, args, keep)
            finally:
                if made:  # ours to close (the cluster too, if we started it)
                    client.close()
                    if cluster is not None:
                        cluster.close()
    per_point = _aggregate(study, chunks, chunk_dir, times)
    table = _table(study, per_point)
    files = _write_table(table, out)
    if figures:
        files += _figures(study, per_point, out)
    rows = sum(int(pp["rows"].sum()) for pp in per_point)
    return StudyResult(study, table, per_point, len(chunks), len(todo), rows, time.perf_counter() - t0, files,
                       spent[0], spent[1], spent[2])


def _cost(p: dict, seeds: int, layout_toml: str) -> float:
    """Rough cost of a chunk (its ordering only): rows x (sensors + a fixed share), a
    continuous motion's quadrature ~4x more."""
    from ..simulation.stream import FIXED_AXIS_STREAM_MOTIONS

    n = layout_toml.count("[[sensor]]")
    w = 1.0 if p["motion"] in FIXED_AXIS_STREAM_MOTIONS else 4.0
    return seeds * p["duration_s"] * p["rate_hz"] * (n + 8) * w


def _timed_block(*args) -> tuple[dict, float, float]:
    """:func:`run_block`, the CPU time of the thread that ran it and its wall time, s.

    The task runs on one thread (the estimator's ``threads=1``, BLAS products below
    OpenBLAS's threading size), so its thread's CPU is the task's; what else a worker
    process spends (Dask's own threads) is the rest of the process's CPU."""
    c0, w0 = time.thread_time(), time.perf_counter()
    res = run_block(*args)
    return res, time.thread_time() - c0, time.perf_counter() - w0


def _run_on(client, todo, args, keep) -> None:
    from dask.distributed import as_completed

    futures = {}
    for c in todo:
        f = client.submit(_timed_block, *args(c), key=f"optosphere-study-{c.name[:-4]}-{id(todo):x}", pure=False)
        futures[f] = c
    try:
        for f in as_completed(futures):
            keep(futures[f], f.result())
    except BaseException:
        client.cancel(list(futures))
        raise


# ---------------------------------------------------------------------------------- results
def _motion_cov(p: dict) -> np.ndarray:
    """Second moment of one interval's increment, rad^2 (3, 3), for the predicted calibration.

    Fixed-axis motions: :func:`~optosphere.simulation.motion_moment`.  Continuous ones: the
    mean ``d d^T`` of 4096 intervals spread over a run of the motion drawn from seed 0 (of a
    manoeuvre: its first 60 s), made isotropic (``trace / 3 I``: each run's axes are random)."""
    from ..simulation import motion_moment
    from ..simulation.simulator import continuous_motion
    from ..simulation.stream import FIXED_AXIS_STREAM_MOTIONS

    dt = 1.0 / p["rate_hz"]
    if p["motion"] in FIXED_AXIS_STREAM_MOTIONS:
        return motion_moment(p["motion"], dt, max_step_deg=p["max_step_deg"], rate_dps=p["rate_dps"])
    # A manoeuvre is stationary after its first turns: 60 s of it stand for a longer run.
    span = min(p["duration_s"], 60.0) if p["motion"] == "manoeuvre" else p["duration_s"]
    m = continuous_motion(p["motion"], span, np.random.default_rng(0), rate_dps=p["rate_dps"],
                          cone_hz=p["cone_hz"], cone_deg=p["cone_deg"])
    n = max(1, int(round(span * p["rate_hz"])))
    t0 = dt * np.unique(np.linspace(0, n - 1, min(n, 4096)).round())
    d = m.dtheta_c(t0, t0 + dt)
    return float(np.mean(np.einsum("ni,ni->n", d, d))) / 3.0 * np.eye(3)


def _aggregate(study: Study, chunks, chunk_dir: Path, times) -> list:
    from ..estimation.predict import predict

    per: list[dict] = []
    for i, p in enumerate(study.points):
        parts = []
        for c in chunks:
            if c.point == i:
                with np.load(chunk_dir / c.name) as z:
                    parts.append({k: z[k] for k in z.files})
        agg = {k: np.concatenate([d[k] for d in parts]) for k in parts[0]}
        order = np.argsort(agg["seed"], kind="stable")
        agg = {k: v[order] for k, v in agg.items()}
        agg["t_s"] = times[i]
        lay = resolve_layout(p, study.base_dir)
        dt = 1.0 / p["rate_hz"]
        n_cal = min(int(round(p["calibration_s"] * p["rate_hz"])), int(round(p["duration_s"] * p["rate_hz"])),
                    MAX_CALIBRATION_ROWS)
        agg["prediction"] = predict(lay, duration_s=p["duration_s"], dt_s=dt, t_s=times[i],
                                    motion_cov=_motion_cov(p),
                                    calibration_samples=max(n_cal, 1))
        per.append(agg)
    return per


def _stats(agg: dict) -> list[tuple]:
    """(statistic, t_s, value, predicted, unit) rows of one design point."""
    e = agg["err_deg"]                      # (S, T)
    pr = agg["prediction"]
    t = agg["t_s"]
    S = len(e)
    rows = []
    with np.errstate(all="ignore"):
        med = np.nanmedian(e, axis=0)
        p95 = np.nanpercentile(e, 95, axis=0)
        mx = np.nanmax(e, axis=0)
        sig = np.sqrt(np.nanmean(e**2, axis=0) / 3.0)
    for j, tj in enumerate(t):
        rows += [("error_median_deg", tj, med[j], pr.median_angle_deg[j], "deg"),
                 ("error_p95_deg", tj, p95[j], pr.p95_angle_deg[j], "deg"),
                 ("error_max_deg", tj, mx[j], np.nan, "deg"),
                 ("sigma_axis_deg", tj, sig[j], pr.sigma_axis_deg[j], "deg")]
    ms = np.radians(sig) ** 2 * 3.0       # mean |eps|^2, rad^2
    ok = np.isfinite(ms)
    D = float(np.sum(t[ok] * ms[ok]) / (3.0 * np.sum(t[ok] ** 2))) if ok.any() else np.nan
    rows.append(("arw_deg_per_sqrt_h", np.nan, math.degrees(math.sqrt(D)) * 60.0 if D >= 0 else np.nan,
                 pr.arw_deg_per_sqrt_h, "deg/sqrt(h)"))
    if "cal_ref_err_deg" in agg:
        for kind, predicted in (("ref", pr.sigma_misalignment_ref_deg), ("self", pr.sigma_misalignment_self_deg)):
            err = agg[f"cal_{kind}_err_deg"]
            rows.append((f"calibration_{kind}_rms_deg", np.nan, float(np.sqrt(np.mean(err**2))),
                         float(np.sqrt(np.mean(predicted**2))), "deg"))
            rows.append((f"calibration_{kind}_sigma_reported_deg", np.nan,
                         float(np.sqrt(np.mean(agg[f"cal_{kind}_sigma_deg"] ** 2))), np.nan, "deg"))
    if "mon" in agg:
        m = agg["mon"].sum(axis=0)
        with np.errstate(all="ignore"):
            rows += [("alarm_rate_fault_free", np.nan, m[1] / m[0] if m[0] else np.nan, np.nan, "per row"),
                     ("isolation_rate", np.nan, m[3] / m[2] if m[2] else np.nan, np.nan, "of faulty sensor-rows"),
                     ("wrong_exclusion_rate", np.nan, m[5] / m[4] if m[4] else np.nan, np.nan,
                      "of the sensor-rows of sensors no fault touches")]
    return [(s, float(tj), float(v), float(pv), u, S) for s, tj, v, pv, u in rows]


def _table(study: Study, per_point: list) -> dict:
    cols = {c: [] for c in (*TABLE_COLUMNS, *study.swept)}
    for i, (p, agg) in enumerate(zip(study.points, per_point)):
        for row in _stats(agg):
            for c, v in zip(TABLE_COLUMNS, (i, study.labels[i], *row)):
                cols[c].append(v)
            for k in study.swept:
                cols[k].append(_fmt(p[k]) if isinstance(p[k], (list, str)) else p[k])
    return cols


def _write_table(table: dict, out: Path) -> list:
    import csv
    import io

    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(table.keys())
    for row in zip(*table.values()):
        w.writerow(["" if isinstance(v, float) and math.isnan(v) else (repr(v) if isinstance(v, float) else v)
                    for v in row])
    atomic_write_text(out / "results.csv", buf.getvalue())
    files = [out / "results.csv"]
    from ..io import parquet

    if not parquet.available():
        import warnings
        warnings.warn("pyarrow is not installed: wrote results.csv only (pip install 'optosphere[parquet]')")
        return files
    parquet.write_columns(out / "results.parquet", table)
    return files + [out / "results.parquet"]


def _figures(study: Study, per_point: list, out: Path) -> list:
    from .figures import _pyplot, save_png

    plt = _pyplot()
    files = []
    n = len(per_point)
    cols = min(4, n)
    rows_ = -(-n // cols)
    fig, axes = plt.subplots(rows_, cols, figsize=(3.6 * cols + 0.6, 2.9 * rows_ + 0.8), squeeze=False,
                             sharex=False, sharey=True)
    for ax in axes.ravel()[n:]:
        ax.set_visible(False)
    for i, (agg, ax) in enumerate(zip(per_point, axes.ravel())):
        t, e, pr = agg["t_s"], agg["err_deg"], agg["prediction"]
        with np.errstate(all="ignore"):
            ax.fill_between(t, np.nanpercentile(e, 5, axis=0), np.nanpercentile(e, 95, axis=0), color="C0",
                            alpha=0.15, lw=0, label="5..95 % (MC)")
            ax.plot(t, np.nanmedian(e, axis=0), "C0-", lw=1.8, label="median (MC)")
            ax.plot(t, np.nanpercentile(e, 95, axis=0), "C3-", lw=1.4, label="95 % (MC)")
            ax.plot(t, np.nanmax(e, axis=0), "C3-", lw=0.6, alpha=0.6, label="max (MC)")
        ax.plot(t, pr.median_angle_deg, "k--", lw=1.0, label="median (predicted)")
        ax.plot(t, pr.p95_angle_deg, "k:", lw=1.2, label="95 % (predicted)")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_title(study.labels[i], fontsize=9)
        ax.grid(True, which="both", alpha=0.25)
        if i % cols == 0:
            ax.set_ylabel("attitude error angle, deg")
        if i // cols == rows_ - 1 or i + cols >= n:
            ax.set_xlabel("time, s")
    axes[0, 0].legend(fontsize=7, loc="upper left")
    fig.suptitle(f"{study.name}: attitude error over time ({len(per_point[0]['err_deg'])} seeds per point)",
                 fontsize=11)
    fig.tight_layout()
    save_png(fig, out / "error-growth.png")
    files.append(out / "error-growth.png")
    if study.swept:
        files.append(_tradeoff(study, per_point, out))
    return files


def _tradeoff(study: Study, per_point: list, out: Path) -> Path:
    """Accuracy at the end of the run against each swept parameter (one panel each); points
    that differ in the other swept parameters are separate lines."""
    from .figures import _pyplot, save_png

    plt = _pyplot()
    sw = study.swept
    fig, axes = plt.subplots(1, len(sw), figsize=(4.8 * len(sw) + 0.5, 3.8), squeeze=False)
    for ax, k in zip(axes[0], sw):
        others = [o for o in sw if o != k]
        groups: dict = {}
        for i, p in enumerate(study.points):
            groups.setdefault(tuple(_fmt(p[o]) for o in others), []).append(i)
        numeric = all(isinstance(study.points[i][k], (int, float)) for i in range(len(study.points)))
        cats = sorted({_fmt(p[k]) for p in study.points}) if not numeric else None
        from matplotlib.lines import Line2D

        handles = []
        for g, (gkey, idx) in enumerate(groups.items()):
            xs = [study.points[i][k] if numeric else cats.index(_fmt(study.points[i][k])) for i in idx]
            order = np.argsort(xs)
            xs = np.asarray(xs, float)[order]
            idx = [idx[j] for j in order]
            with np.errstate(all="ignore"):
                p95 = [np.nanpercentile(per_point[i]["err_deg"][:, -1], 95) for i in idx]
                sig = [np.sqrt(np.nanmean(per_point[i]["err_deg"][:, -1] ** 2) / 3.0) for i in idx]
            pred = [per_point[i]["prediction"].sigma_axis_deg[-1] for i in idx]
            c = f"C{g % 10}"
            ax.plot(xs, p95, "o-", color=c, lw=1.6)
            ax.plot(xs, sig, "s--", color=c, lw=1.0, ms=4)
            ax.plot(xs, pred, ":", color="k", lw=1.0)
            if others:
                handles.append(Line2D([], [], color=c, lw=3, label=", ".join(f"{o}={v}" for o, v in zip(others, gkey))))
        handles += [Line2D([], [], color="0.3", marker="o", lw=1.6, label="95 % of the error angle (MC)"),
                    Line2D([], [], color="0.3", marker="s", ls="--", lw=1.0, ms=4, label="1σ per axis (MC)"),
                    Line2D([], [], color="k", ls=":", lw=1.0, label="1σ per axis (predicted)")]
        if numeric:
            vals = np.array([p[k] for p in study.points], float)
            if vals.min() > 0 and vals.max() / vals.min() >= 4:
                from matplotlib.ticker import NullFormatter, ScalarFormatter

                ax.set_xscale("log")
                ax.set_xticks(sorted(set(vals.tolist())))
                ax.xaxis.set_major_formatter(ScalarFormatter())
                ax.xaxis.set_minor_formatter(NullFormatter())
        else:
            ax.set_xticks(range(len(cats)), cats, rotation=20, fontsize=8)
        ax.set_yscale("log")
        ax.set_xlabel(k)
        ax.set_ylabel("attitude error, deg")
        ax.grid(True, which="both", alpha=0.25)
        ax.legend(handles=handles, fontsize=7)
    fig.suptitle(f"{study.name}: accuracy at the end of the run against the swept parameters", fontsize=11)
    fig.tight_layout()
    save_png(fig, out / "tradeoff.png")
    return out / "tradeoff.png"
