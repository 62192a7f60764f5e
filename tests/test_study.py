"""Design studies on Dask (reports/study.py): reproducible whatever the workers, resumable,
and the Monte Carlo spread where the closed-form predictor says it is."""

import math
import os

import numpy as np
import pytest

if os.environ.get("CI") == "true":
    from dask import distributed  # the test extra installs it: missing in CI is a failure, not a skip
else:
    distributed = pytest.importorskip("dask.distributed", reason="needs dask[distributed] (the test extra)")

from optosphere.cli import main  # noqa: E402
from optosphere.reports.study import load_study, run_study  # noqa: E402

SEEDS = 800
SEEDS_2 = 120
STUDY = f"""
[study]
name = "small"
seeds = {SEEDS}
seed = 7
seeds_per_chunk = 100
chunk_rows = 256
times_s = [1, 4, 10]

[base]
duration_s = 10

[[point]]
label = "octant"

[[point]]
label = "built with errors, a stuck sensor"
seeds = {SEEDS_2}
misalignment_spread_deg = 0.5
faults = ["stuck:s3:5:3"]
calibration_s = 4
estimator_layout = "reference-calibrated"
"""


def _cluster(n):
    cluster = distributed.LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                       dashboard_address=None, silence_logs=40)
    return cluster, distributed.Client(cluster)


@pytest.fixture(scope="module")
def study_file(tmp_path_factory):
    p = tmp_path_factory.mktemp("study") / "small.toml"
    p.write_text(STUDY)
    return p


def _smaller(text, seeds=100, seeds_2=24, per_chunk=20):
    return (text.replace(f"seeds = {SEEDS}", f"seeds = {seeds}").replace(f"seeds = {SEEDS_2}", f"seeds = {seeds_2}")
            .replace("seeds_per_chunk = 100", f"seeds_per_chunk = {per_chunk}"))


@pytest.fixture(scope="module")
def reference(study_file, tmp_path_factory):
    """The study in this process, no Dask."""
    st = load_study(study_file)
    return run_study(st, tmp_path_factory.mktemp("serial"), workers=0, quiet=True)


def _same(a, b):
    for k in a.table:
        va, vb = np.asarray(a.table[k]), np.asarray(b.table[k])
        if va.dtype.kind == "f":
            assert np.array_equal(va, vb, equal_nan=True), k
        else:
            assert list(va) == list(vb), k


def test_bit_identical_with_one_and_two_workers_and_resumes(tmp_path):
    f = tmp_path / "identity.toml"
    f.write_text(_smaller(STUDY))
    st = load_study(f)
    serial = run_study(st, tmp_path / "serial", workers=0, quiet=True, figures=False)
    cluster1, client1 = _cluster(1)
    try:
        one = run_study(st, tmp_path / "one", client=client1, quiet=True, figures=False)
    finally:
        client1.close()
        cluster1.close()
    cluster2, client2 = _cluster(2)
    try:
        two = run_study(st, tmp_path / "two", client=client2, quiet=True, figures=False)
        # The command on an existing cluster (--scheduler): the same table, byte for byte.
        assert main(["study", str(f), "--out", str(tmp_path / "cli"), "--scheduler", cluster2.scheduler_address,
                     "--no-figures", "--quiet"]) == 0
        assert (tmp_path / "cli" / "results.csv").read_bytes() == (tmp_path / "serial" / "results.csv").read_bytes()

        # Interrupted after 3 chunks are kept, then resumed: only the rest is computed.
        def stop(done, total):
            if done >= 3:
                raise KeyboardInterrupt

        with pytest.raises(KeyboardInterrupt):
            run_study(st, tmp_path / "resumed", client=client2, quiet=True, figures=False, on_chunk=stop)
        kept = len(list((tmp_path / "resumed" / "chunks").glob("*.npz")))
        assert 3 <= kept < one.chunks
        resumed = run_study(st, tmp_path / "resumed", client=client2, quiet=True, figures=False)
    finally:
        client2.close()
        cluster2.close()
    assert resumed.computed == one.chunks - kept
    assert serial.chunks == 5 + 2
    for r in (one, two, resumed):
        _same(serial, r)
        for a, b in zip(serial.per_point, r.per_point):
            for k in a:
                if isinstance(a[k], np.ndarray):
                    assert np.array_equal(a[k], b[k], equal_nan=True), k
    assert serial.rows == (100 + 24) * 500


def _value(result, point, statistic, t=None):
    tab = result.table
    for i in range(len(tab["statistic"])):
        if tab["point"][i] == point and tab["statistic"][i] == statistic and (
                t is None or abs(tab["t_s"][i] - t) < 1e-9):
            return tab["value"][i], tab["predicted"][i]
    raise KeyError(statistic)


def test_monte_carlo_sigma_agrees_with_predict(reference):
    """sigma_axis^2 = mean |eps|^2 / 3 over 800 seeds; |eps|^2 / sigma^2 is chi-square with 3
    degrees of freedom, so the relative 1-sigma of the estimate is 1/sqrt(6 * 800) = 1.4 %:
    5 % is 3.5 of it."""
    for t in (1.0, 4.0, 10.0):
        mc, pred = _value(reference, 0, "sigma_axis_deg", t)
        assert mc == pytest.approx(pred, rel=0.05), t
    mc, pred = _value(reference, 0, "arw_deg_per_sqrt_h")
    assert mc == pytest.approx(pred, rel=0.05)
    # The paper's set-up: 0.0947 deg/sqrt(h) (octant, r = 100 mm, 0.0009 mm at 50 Hz).
    assert pred == pytest.approx(math.degrees(0.0009 / 100 * math.sqrt(3 / 16) * math.sqrt(50)) * 60, rel=1e-12)


def test_calibration_and_fault_figures(reference):
    ref, ref_pred = _value(reference, 1, "calibration_ref_rms_deg")
    slf, slf_pred = _value(reference, 1, "calibration_self_rms_deg")
    # rms over 120 seeds x 8 sensors (relative 1-sigma ~1/sqrt(2 * 960) = 2.3 %): within 10 % of
    # the information matrix's 1-sigma.
    assert ref == pytest.approx(ref_pred, rel=0.10)
    assert slf == pytest.approx(slf_pred, rel=0.10)
    assert slf_pred > ref_pred
    iso, _ = _value(reference, 1, "isolation_rate")
    wrong, _ = _value(reference, 1, "wrong_exclusion_rate")
    alarms, _ = _value(reference, 1, "alarm_rate_fault_free")
    # A stuck sensor during random motion is caught within a few rows; the others stay in.
    assert iso > 0.95
    assert wrong < 0.001
    # False alarms: the monitor's per-row false-alarm probability is 1e-4 (its default).
    assert alarms < 1e-3


def test_study_cli_writes_table_and_figures(study_file, tmp_path, capsys):
    small = tmp_path / "tiny.toml"
    small.write_text(_smaller(STUDY, 12, 6, 6))
    out = tmp_path / "out"
    assert main(["study", str(small), "--out", str(out), "--workers", "0", "--quiet"]) == 0
    for name in ("results.csv", "results.parquet", "error-growth.png", "tradeoff.png", "study.json"):
        assert (out / name).stat().st_size > 0, name
    import pyarrow.parquet as pq

    tab = pq.read_table(out / "results.parquet").to_pydict()
    csv_lines = (out / "results.csv").read_text().splitlines()
    assert len(csv_lines) == 1 + len(tab["statistic"])
    assert {"error_p95_deg", "sigma_axis_deg", "arw_deg_per_sqrt_h", "calibration_self_rms_deg",
            "isolation_rate"} <= set(tab["statistic"])
    # A different study into the same folder is refused (exit 2), the kept chunks untouched.
    small.write_text(_smaller(STUDY, 13, 6, 6))
    assert main(["study", str(small), "--out", str(out), "--workers", "0", "--quiet"]) == 2
    assert "different study" in capsys.readouterr().err


def test_estimate_many_logs_in_process_and_on_a_local_cluster(tmp_path, capsys, monkeypatch):
    import optosphere as osp

    lay = osp.Layout.octant()
    layout_path = tmp_path / "layout.toml"
    lay.to_toml(layout_path)
    runs = tmp_path / "runs"
    runs.mkdir()
    for s in (1, 2, 3):
        osp.simulate(lay, duration_s=4.0, seed=s).log.write_csv(runs / f"r{s}.csv")
    # One log, one output: the ordinary command.
    assert main(["estimate", str(runs / "r2.csv"), "--layout", str(layout_path), "--out", str(tmp_path / "one.csv"),
                 "--quiet"]) == 0
    capsys.readouterr()
    monkeypatch.chdir(tmp_path)
    assert main(["estimate", "runs/r*.csv", "--layout", str(layout_path), "--out", "serial", "--workers", "0",
                 "--quiet"]) == 0
    summary = capsys.readouterr().out.splitlines()
    assert summary[0].startswith("log,attitude,rows,final_sigma_deg")
    assert [line.split(",")[0] for line in summary[1:]] == ["runs/r1.csv", "runs/r2.csv", "runs/r3.csv"]
    assert all(line.split(",")[2] == "200" for line in summary[1:])
    assert (tmp_path / "serial" / "summary.csv").read_text().splitlines() == summary
    assert (tmp_path / "serial" / "r2-attitude.csv").read_bytes() == (tmp_path / "one.csv").read_bytes()
    assert main(["estimate", "runs/r1.csv", "runs/r2.csv", "runs/r3.csv", "--layout", str(layout_path),
                 "--out", "cluster", "--workers", "2", "--quiet"]) == 0
    for s in (1, 2, 3):
        assert ((tmp_path / "cluster" / f"r{s}-attitude.csv").read_bytes()
                == (tmp_path / "serial" / f"r{s}-attitude.csv").read_bytes())


CONE = """
[study]
name = "cone"
seeds = 24
seed = 3
times_s = [5, 20]

[base]
motion = "coning"
rate_hz = 200
duration_s = 20
cone_deg = 1.0

[grid]
cone_hz = [1, 4, 16]
motion_model = ["continuous", "fixed-axis"]
"""


def test_coning_study_matches_simulate_and_estimate(tmp_path):
    """A sweep of cone frequency: the error grows with the frequency (the fixed-axis model
    misses the cone's rectified rate, the continuous one the coning correction's residual),
    and each point's rms error angle at 20 s is that of the direct path, simulate + estimate
    over the same number of seeds.  The seeds differ (a study's are spawned per point), so the
    two agree within the Monte Carlo spread: sigma from 24 seeds x 3 axes has a relative
    1-sigma of 1/sqrt(2 * 72) = 8 % where noise dominates, 12 % for the difference of two
    (40 % is 3.4 of it); the drift of a cone at 16 Hz is deterministic (the random axis and
    phase do not change its size): 5 %."""
    import optosphere as osp
    from optosphere.reports.study import _error_angle_deg

    f = tmp_path / "cone.toml"
    f.write_text(CONE)
    res = run_study(load_study(f), tmp_path / "out", workers=0, quiet=True, figures=False)
    lay = osp.Layout.octant()
    got = {}
    for i, p in enumerate(res.study.points):
        mc, _ = _value(res, i, "sigma_axis_deg", 20.0)
        direct = []
        for seed in range(24):
            sim = osp.simulate(lay, duration_s=20.0, dt_s=0.005, seed=100 + seed, motion_kind="coning",
                               cone_hz=p["cone_hz"], cone_deg=1.0)
            est = osp.Estimator(lay, uncertainty=False, motion_model=p["motion_model"])
            direct.append(_error_angle_deg(est.batch(sim.log.counts, sim.t, euler=False).quat[-1:], sim.quat[-1:])[0])
        sd = math.sqrt(np.mean(np.square(direct)) / 3.0)
        got[(p["cone_hz"], p["motion_model"])] = mc
        drift = p["cone_hz"] == 16 and p["motion_model"] == "fixed-axis"
        assert mc == pytest.approx(sd, rel=0.05 if drift else 0.4), (p["cone_hz"], p["motion_model"])
    for model in ("continuous", "fixed-axis"):
        assert got[(1.0, model)] < got[(16.0, model)]
    assert got[(16.0, "fixed-axis")] > 10 * got[(16.0, "continuous")]
