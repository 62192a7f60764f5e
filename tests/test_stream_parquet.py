"""Logs larger than memory (estimate in pieces = estimate at once) and Parquet files (issue 13)."""

from __future__ import annotations

import os
import threading
import warnings

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import main
from optosphere.errors import InputError
from optosphere.estimation.stream import estimate_pieces
from optosphere.io import parquet
from optosphere.io.log import iter_log
from optosphere.simulation.faults import Fault
from optosphere.estimation.track import FLAG_AFTER_GAP

TRACK_FIELDS = ("t", "quat", "euler_deg", "phi_c", "cov_c", "sigma_euler_deg", "n_used", "flags", "chi2",
                "chi2_dof", "excluded")


def need_pyarrow():
    """pyarrow is the optional extra 'parquet': a user without it skips, CI (test extra) must run."""
    if not parquet.available():
        if os.environ.get("CI") == "true":
            pytest.fail("pyarrow is missing in CI: the test extra installs it")
        pytest.skip('pyarrow is not installed (pip install "optosphere[parquet]")')


@pytest.fixture(scope="module")
def faulty():
    """A log with what carries state across rows: a stuck sensor (exclusion, hold-off,
    re-admission), a lost one (missing readings: other patterns, the window test's run
    lengths) and a gap where too few sensors read (unsolved rows, FLAG_AFTER_GAP)."""
    layout = osp.Layout.octant()
    faults = [Fault("stuck", ("s3",), 3.0, 2.0), Fault("nan", ("s5",), 6.0, 1.0),
              Fault("nan", ("s1", "s2", "s4", "s6", "s7", "s8"), 8.0, 0.03)]
    sim = osp.simulate(layout, duration_s=12.0, dt_s=0.01, rounding=True, seed=5, faults=faults)
    return sim


def concat(tracks):
    out = {}
    for f in TRACK_FIELDS:
        parts = [getattr(t, f) for t in tracks]
        out[f] = None if parts[0] is None else np.concatenate(parts)
    return out


def assert_same(whole: osp.Track, parts: dict):
    for f in TRACK_FIELDS:
        a, b = getattr(whole, f), parts[f]
        assert (a is None) == (b is None), f
        if a is not None:
            # Bit for bit: the same C code, state carried between pieces.
            np.testing.assert_array_equal(a, b, err_msg=f)


@pytest.mark.parametrize("piece", [1, 37, 500])
def test_estimate_in_pieces_is_estimate_at_once(faulty, piece):
    log = faulty.log
    whole = osp.estimate(log, faulty.layout)
    assert (whole.flags & osp.estimation.FLAG_UNSOLVED).any() and whole.excluded.any()  # the state matters
    tracks = []
    summary = estimate_pieces(lambda: (log.slice(i, i + piece) for i in range(0, len(log), piece)),
                              faulty.layout, tracks.extend)
    assert_same(whole, concat(tracks))
    assert summary.rows == len(log) and summary.unsolved == int(whole.gaps[-1])
    assert summary.excluded_any == int(np.bitwise_or.reduce(whole.excluded))


def test_a_layout_that_does_not_fit_needs_one_pass_only():
    # A layout that does not fit its sensors: the monitor suspends exclusion row by row
    # (MonitorConfig.mismatch_rows), from the rows before, so pieces give the rows of one
    # estimate() call in a single pass (there used to be a log-level rule and a second pass).
    design = osp.Layout.octant()
    truth = design.with_errors(misalignment_deg=np.linspace(3.1, 3.8, 8))
    sim = osp.simulate(design, truth_layout=truth, noise=False, duration_s=10.0, seed=2)
    with pytest.warns(osp.estimation.RedundancyWarning, match="calibration does not fit"):
        whole = osp.estimate(sim.log, design)
    passes = []
    with pytest.warns(osp.estimation.RedundancyWarning, match="calibration does not fit"):
        summary = estimate_pieces(lambda: (sim.log.slice(i, i + 64) for i in range(0, len(sim.log), 64)),
                                  design, lambda ts: passes.append(list(ts)))
    assert not summary.relaxed and len(passes) == 1
    assert_same(whole, concat(passes[0]))
    assert whole.excluded.any() and not whole.excluded[-100:].any()  # suspended


def test_unmonitored_and_without_uncertainty_in_pieces(faulty):
    log = faulty.log
    for kw in ({"monitor": False}, {"uncertainty": False}):
        whole = osp.estimate(log, faulty.layout, **kw)
        tracks = []
        estimate_pieces(lambda: (log.slice(i, i + 100) for i in range(0, len(log), 100)), faulty.layout,
                        tracks.extend, **kw)
        assert_same(whole, concat(tracks))


def test_buffers_released_by_the_consumer_are_written_again(faulty, monkeypatch):
    # The pipeline's output arrays: a track released by its consumer lends its arrays to a later
    # piece (one set for a consumer that is done with each track before the next is made),
    # one not released keeps its rows, and either way the rows are those of estimate() at once.
    from optosphere.estimation import stream
    from optosphere.estimation.stream import TrackBuffers

    monkeypatch.setattr(stream, "SHORT_ROWS", 100)  # four pieces of 300 rows, none joined
    log = faulty.log
    whole = osp.estimate(log, faulty.layout)
    pieces = lambda: (log.slice(i, i + 300) for i in range(0, len(log), 300))  # noqa: E731
    buffers, copies, bases = TrackBuffers(), [], set()

    def consume(tracks):
        for track in tracks:
            assert track.quat.base is not None  # a view of the set's arrays (id(None) would be one id too)
            bases.add(id(track.quat.base))
            copies.append({f: None if getattr(track, f) is None else getattr(track, f).copy() for f in TRACK_FIELDS})
            buffers.release(track)

    estimate_pieces(pieces, faulty.layout, consume, buffers=buffers)
    assert len(copies) == 4 and len(bases) == 1  # four pieces, one set of arrays
    assert_same(whole, {f: None if copies[0][f] is None else np.concatenate([c[f] for c in copies])
                        for f in TRACK_FIELDS})
    kept = []
    estimate_pieces(pieces, faulty.layout, kept.extend, buffers=TrackBuffers())  # nothing released
    assert len({id(t.quat.base) for t in kept}) == 4
    assert_same(whole, concat(kept))
    est = osp.Estimator(faulty.layout, monitor=True)
    with pytest.raises(ValueError, match="room for 10 rows"):
        est.batch(log.counts[:11], log.t[:11], out=est.outputs(10))


def test_iter_log_pieces_are_the_log(tmp_path, faulty, monkeypatch):
    from optosphere.io import _csv

    path = tmp_path / "log.csv.gz"
    faulty.log.write_csv(path)
    whole = osp.read_log(path, faulty.layout)
    monkeypatch.setattr(_csv, "CHUNK_BYTES", 4096)  # many text pieces, cut mid-line
    for rows in (97, 13):  # pieces spanning several text pieces, and text pieces cut into several
        pieces = list(iter_log(path, faulty.layout, chunk_rows=rows))
        # Text pieces of ~60 lines are joined and cut into pieces of exactly chunk_rows rows (the
        # pieces of the same log as Parquet: the estimate in pieces does not depend on the format).
        assert len(pieces) > 10 and {len(p) for p in pieces[:-1]} == {rows} and 0 < len(pieces[-1]) <= rows
        np.testing.assert_array_equal(np.concatenate([p.t for p in pieces]), whole.t)
        np.testing.assert_array_equal(np.concatenate([p.counts for p in pieces]), whole.counts)
        np.testing.assert_array_equal(np.concatenate([p.squal for p in pieces]), whole.squal)


def test_iter_log_errors_name_the_files_line(tmp_path, faulty, monkeypatch):
    from optosphere.io import _csv

    monkeypatch.setattr(_csv, "CHUNK_BYTES", 2048)
    path = tmp_path / "log.csv"
    faulty.log.slice(0, 400).write_csv(path)
    lines = path.read_text().splitlines()
    bad = list(lines)
    bad[300] = bad[300].replace(",", ",x", 1)  # line 301 of the file
    path.write_text("\n".join(bad) + "\n")
    with pytest.raises(InputError, match="line 301"):
        list(iter_log(path, faulty.layout, chunk_rows=50))
    back = list(lines)
    back[250] = back[100]  # time goes back at line 251, in a later piece than line 101
    path.write_text("\n".join(back) + "\n")
    with pytest.raises(InputError, match="line 25[12].*t"):
        list(iter_log(path, faulty.layout, chunk_rows=50))


def test_parquet_log_round_trip(tmp_path, faulty):
    need_pyarrow()
    log = faulty.log
    log.write(tmp_path / "log.parquet")
    back = osp.read_log(tmp_path / "log.parquet", faulty.layout)
    np.testing.assert_array_equal(back.t, log.t)
    np.testing.assert_array_equal(back.counts, log.counts)  # NaN (no reading) is a null and back
    np.testing.assert_array_equal(back.squal, log.squal)
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "log.parquet")
    assert table.column_names[:3] == ["t", "s1_dx", "s1_dy"]  # the CSV log's columns
    assert str(table.schema.field("s5_dx").type) == "int32" and table.column("s5_dx").null_count > 0
    pieces = list(iter_log(tmp_path / "log.parquet", faulty.layout, chunk_rows=100))
    np.testing.assert_array_equal(np.concatenate([p.counts for p in pieces]), log.counts)


def test_cli_parquet_and_csv_give_the_same_attitude(tmp_path, faulty, capsys):
    need_pyarrow()
    layout_path = tmp_path / "layout.toml"
    faulty.layout.to_toml(layout_path)
    faulty.log.write_csv(tmp_path / "log.csv")
    assert main(["convert", str(tmp_path / "log.csv"), str(tmp_path / "log.parquet"), "--quiet"]) == 0
    # A Parquet file has no comment lines: the CSV log's "# motion_model: fixed-axis" (the
    # paper's steps) does not survive the conversion, so the model is given (docs/motion.md).
    assert main(["estimate", str(tmp_path / "log.parquet"), "--layout", str(layout_path), "--out",
                 str(tmp_path / "att.parquet"), "--chunk-rows", "250", "--motion-model", "fixed-axis", "--quiet"]) == 0
    whole = osp.estimate(osp.read_log(tmp_path / "log.csv", faulty.layout), faulty.layout)
    assert whole.motion_model == "fixed-axis"
    import pyarrow.parquet as pq

    table = pq.read_table(tmp_path / "att.parquet")
    np.testing.assert_array_equal(table.column("qw").to_numpy(zero_copy_only=False), whole.quat[:, 0])
    np.testing.assert_array_equal(table.column("excluded").to_numpy(), whole.excluded)
    osp.io.write_attitude(tmp_path / "truth.parquet", faulty.t, faulty.quat, faulty.euler_deg)
    t, q = osp.io.read_attitude(tmp_path / "truth.parquet")  # a reference for calibrate, as Parquet
    np.testing.assert_array_equal(t, faulty.t)
    np.testing.assert_allclose(q, faulty.quat * np.sign(faulty.quat[:, :1]), rtol=0, atol=1e-15)
    # Parquet -> CSV -> Parquet keeps every value (floats with all their digits).
    assert main(["convert", str(tmp_path / "att.parquet"), str(tmp_path / "att.csv"), "--quiet"]) == 0
    assert main(["convert", str(tmp_path / "att.csv"), str(tmp_path / "att2.parquet"), "--quiet"]) == 0
    again = pq.read_table(tmp_path / "att2.parquet")
    assert again.schema == table.schema and again.equals(table)
    # Never onto its own input.
    assert main(["convert", str(tmp_path / "att.csv"), str(tmp_path / "att.csv")]) == 2
    assert "same file" in capsys.readouterr().err


def test_without_pyarrow_parquet_is_a_user_error(tmp_path, monkeypatch, faulty):
    import sys

    monkeypatch.setitem(sys.modules, "pyarrow", None)  # import pyarrow -> ImportError
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with pytest.raises(InputError, match=r'pip install "optosphere\[parquet\]"'):
        faulty.log.write(tmp_path / "log.parquet")
    assert not (tmp_path / "log.parquet").exists()
    faulty.log.slice(0, 10).write(tmp_path / "log.csv")  # the CSV path needs no pyarrow


def test_simulate_calibrate_estimate_with_parquet_files(tmp_path):
    # Every command where a CSV goes, a .parquet goes: the same run through CSV and through
    # Parquet files gives the same calibration and attitude (to the CSV's 15 decimals).
    need_pyarrow()
    atts = {}
    for fmt in ("csv", "parquet"):
        d = tmp_path / fmt
        assert main(["simulate", "--out", str(d), "--duration", "20", "--quiet", "--misalignment-deg",
                     "2,-1,1,0,0,1,-2,1"] + (["--parquet"] if fmt == "parquet" else [])) == 0
        assert main(["calibrate", str(d / f"log.{fmt}"), "--layout", str(d / "layout.toml"), "--reference",
                     str(d / f"truth.{fmt}"), "--out", str(d / "cal.toml")]) == 0
        assert main(["estimate", str(d / f"log.{fmt}"), "--layout", str(d / "cal.toml"), "--out",
                     str(d / f"att.{fmt}"), "--quiet"]) == 0
        atts[fmt] = osp.io.read_attitude(d / f"att.{fmt}")
    assert (tmp_path / "parquet" / "log.parquet").exists() and not (tmp_path / "parquet" / "log.csv").exists()
    np.testing.assert_allclose(atts["parquet"][0], atts["csv"][0], rtol=0, atol=1e-9)  # t: 9 decimals in CSV
    np.testing.assert_allclose(atts["parquet"][1], atts["csv"][1], rtol=0, atol=1e-9)


def test_parquet_pieces_kept_by_the_caller_stay_as_they_were(tmp_path, faulty):
    # The reader fills a piece's arrays again once nothing refers to them (no fresh memory for
    # every piece): a piece that is kept must not change while later ones are read, and the
    # pieces dropped on the way must have held the rows they were given.
    need_pyarrow()
    log = faulty.log
    clean = osp.Log(log.t, np.nan_to_num(log.counts), None, log.names)  # int32 columns without nulls
    for source in (log, clean):
        path = tmp_path / "log.parquet"
        source.write(path)
        kept, copies = [], []
        for k, piece in enumerate(iter_log(path, faulty.layout, chunk_rows=64)):
            copies.append((piece.t.copy(), piece.counts.copy()))
            if k % 3 == 0:
                kept.append((k, piece))
            del piece
        np.testing.assert_array_equal(np.concatenate([c[1] for c in copies]), source.counts)
        np.testing.assert_array_equal(np.concatenate([c[0] for c in copies]), source.t)
        for k, piece in kept:
            np.testing.assert_array_equal(piece.counts, copies[k][1])
            np.testing.assert_array_equal(piece.t, copies[k][0])
        assert not kept[0][1].counts.flags.writeable


def _parquet_log(path, t, counts, types=None, nan_as_value=False):
    """A Parquet log written by pyarrow itself: column types and nulls as another program's
    (int32 counts, NaN a null; ``nan_as_value``: float64 counts with NaN values, no nulls,
    as ``pa.array`` of a NumPy column or polars writes them)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = {"t": pa.array(t)}
    for i in range(counts.shape[1]):
        for a, name in enumerate(("dx", "dy")):
            v = counts[:, i, a]
            typ = (types or {}).get(f"s{i + 1}_{name}", pa.int32())
            cols[f"s{i + 1}_{name}"] = (pa.array(v) if nan_as_value else
                                        pa.array(np.where(np.isnan(v), 0, v).astype(typ.to_pandas_dtype()),
                                                 mask=np.isnan(v), type=typ))
    pq.write_table(pa.table(cols), path, row_group_size=50)


def _whole_counts(faulty, n):
    """The first n rows of the faulty log as whole counts, every reading present, and their t."""
    counts = np.round(faulty.log.counts[:n]).copy()
    counts[np.isnan(counts)] = 0.0
    return (np.arange(n) + 1) * 0.01, counts


def test_columns_with_a_value_in_every_row_are_required_fields(tmp_path, faulty):
    # An attitude file's t and integer columns have a value in every row: required Parquet
    # fields (no definition levels); the other columns stay nullable, an unsolved row's
    # attitude a null, and every reader sees the same values.  A table made elsewhere whose
    # flags lack a value in a row converts too: that column nullable, the empty cell a null.
    need_pyarrow()
    import pyarrow.parquet as pq

    from optosphere.io.attitude import REQUIRED_COLUMNS

    track = osp.estimate(faulty.log, faulty.layout)
    track.write(tmp_path / "att.parquet")
    table = pq.read_table(tmp_path / "att.parquet")
    for f in table.schema:
        assert f.nullable == (f.name not in REQUIRED_COLUMNS), f.name
    assert table.column("qw").null_count == int(np.isnan(track.quat[:, 0]).sum()) > 0
    t, q, extra = osp.io.attitude.read_attitude_columns(tmp_path / "att.parquet")
    np.testing.assert_array_equal(t, track.t)
    np.testing.assert_array_equal(extra["flags"], track.flags)
    assert main(["convert", str(tmp_path / "att.parquet"), str(tmp_path / "att.csv"), "--quiet"]) == 0
    lines = (tmp_path / "att.csv").read_text().splitlines()
    k = lines[0].split(",").index("flags")
    row = next(i for i in range(1, len(lines)) if not lines[i].startswith("#")) + 698  # after the comments
    cells = lines[row].split(",")
    cells[k] = ""  # no flags in row 698
    lines[row] = ",".join(cells)
    (tmp_path / "att.csv").write_text("\n".join(lines) + "\n")
    assert main(["convert", str(tmp_path / "att.csv"), str(tmp_path / "back.parquet"), "--quiet"]) == 0
    back = pq.read_table(tmp_path / "back.parquet")
    assert back.schema.field("flags").nullable and not back.schema.field("t").nullable
    flags = back.column("flags").to_pylist()
    assert flags[698] is None and flags[:698] + flags[699:] == list(track.flags[:698]) + list(track.flags[699:])
    with pytest.raises(parquet.MissingValue, match="'t'"):  # a writer told t is always there
        parquet.write_table(tmp_path / "bad.parquet", ["t", "x"], np.array([[1.0, 2.0], [np.nan, 3.0]]),
                            required=[True, False])
    assert not (tmp_path / "bad.parquet").exists()


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="named pipes (os.mkfifo) are POSIX only")
def test_convert_reads_a_pipe_once(tmp_path):
    # A table whose integer column lacks a value, from a named pipe: converted in one pass
    # with every column nullable (reading the pipe again, to convert with the column
    # nullable, hung on the second open).
    need_pyarrow()
    import pyarrow.parquet as pq

    fifo = tmp_path / "att.csv"
    os.mkfifo(fifo)
    text = ("t,qw,qx,qy,qz,psi_z_deg,psi_y_deg,psi_x_deg,n_sensors,flags\n"
            "0,1,0,0,0,0,0,0,8,0\n0.001,1,0,0,0,0,0,0,,\n0.002,1,0,0,0,0,0,0,7,1\n")

    def feed():
        with open(fifo, "w") as f:
            f.write(text)

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    status = []
    conv = threading.Thread(target=lambda: status.append(main(["convert", str(fifo), str(tmp_path / "out.parquet"),
                                                                    "--quiet"])), daemon=True)
    conv.start()
    conv.join(timeout=20)
    assert not conv.is_alive(), "convert hung on the pipe"
    assert status == [0]
    table = pq.read_table(tmp_path / "out.parquet")
    assert table.column("n_sensors").to_pylist() == [8, None, 7]
    assert table.column("t").to_pylist() == [0.0, 0.001, 0.002]


def test_parquet_log_errors_name_the_row_and_field(tmp_path, faulty):
    # What the fast paths of the Parquet reader skip (whole int32 counts without nulls) is still
    # refused where it can occur: counts out of range in a 64-bit column, t not finite or not
    # increasing, t in ms; a reading with one axis null is missing as a whole.
    need_pyarrow()
    import pyarrow as pa

    layout = faulty.layout
    t, counts = _whole_counts(faulty, 200)
    path = tmp_path / "log.parquet"

    big = counts.copy()
    big[123, 2, 1] = 2.0**40
    _parquet_log(path, t, big, {"s3_dy": pa.int64()})
    for read in (lambda: osp.read_log(path, layout), lambda: list(iter_log(path, layout, chunk_rows=64))):
        with pytest.raises(InputError, match=r"beyond any sensor's 32-bit register.*line 125.*s3_dy|line 125.*s3_dy"):
            read()
    for k, what in ((77, np.nan), (150, t[149])):
        bad = t.copy()
        bad[k] = what
        _parquet_log(path, bad, counts)
        for read in (lambda: osp.read_log(path, layout), lambda: list(iter_log(path, layout, chunk_rows=64))):
            with pytest.raises(InputError, match=f"line {k + 2}.*t|t.*line {k + 2}"):
                read()
    _parquet_log(path, t * 1000.0, counts)
    with pytest.raises(InputError, match="--time-unit ms"):
        osp.read_log(path, layout)
    half = counts.copy()
    half[40, 1, 0] = np.nan  # s2_dx null, s2_dy a number
    _parquet_log(path, t, half)
    for back in (osp.read_log(path, layout).counts, np.concatenate([p.counts for p in iter_log(path, layout, 64)])):
        assert np.isnan(back[40, 1]).all() and np.isfinite(np.delete(back, 40, axis=0)).all()
    _parquet_log(path, t, counts)
    np.testing.assert_array_equal(osp.read_log(path, layout).counts, counts)


def test_parquet_float_counts_with_nan_values_pair_like_csv(tmp_path, faulty):
    # A float64 column can hold NaN as a value, not a null (pa.array of a NumPy column, polars):
    # a reading with one axis NaN is then missing as a whole, as from the same log as CSV, and
    # both engines count the sensor out of that row.
    need_pyarrow()
    import pyarrow.parquet as pq

    layout = faulty.layout
    t, counts = _whole_counts(faulty, 300)
    counts[10, 0, 1] = np.nan  # s1_dy NaN, s1_dx a number
    path = tmp_path / "log.parquet"
    _parquet_log(path, t, counts, nan_as_value=True)
    assert pq.read_table(path).column("s1_dy").null_count == 0  # NaN stayed a value
    csv = tmp_path / "log.csv"
    osp.Log(t, counts).write(csv)
    for back in (osp.read_log(path, layout), osp.read_log(csv, layout)):
        assert np.isnan(back.counts[10, 0]).all() and not back.valid[10, 0]
    pieces = np.concatenate([p.counts for p in iter_log(path, layout, 64)])
    assert np.isnan(pieces[10, 0]).all()
    log = osp.read_log(path, layout)
    for backend in ("c", "numpy"):
        tr = osp.estimate(log, layout, backend=backend)
        assert tr.n_used[10] == layout.n_sensors - 1, backend


@pytest.mark.parametrize("decimate", [1, 3])
def test_a_jump_in_t_flags_the_same_rows_in_pieces(faulty, decimate):
    # Rows lost (a jump in t) flag every later row after-gap; in pieces (the jump inside a piece
    # and at the first row of one) as in the whole log at once, and t must still increase
    # from one piece to the next.
    log = faulty.log
    keep = np.r_[0:300, 340:700, 760:len(log)]
    lost = osp.Log(log.t[keep], log.counts[keep], log.squal[keep], log.names)
    with pytest.warns(UserWarning, match="after-gap"):
        whole = osp.estimate(lost, faulty.layout, decimate=decimate)
    assert (whole.flags & FLAG_AFTER_GAP).any() and not (whole.flags[:90] & FLAG_AFTER_GAP).any()
    for piece in (120, 300):  # 300: the jump is the first row of the second piece
        tracks = []
        with pytest.warns(UserWarning, match="after-gap"):
            summary = estimate_pieces(lambda: (lost.slice(i, i + piece) for i in range(0, len(lost), piece)),
                                      faulty.layout, tracks.extend, decimate=decimate)
        assert summary.first_gap_row == 300 and summary.gaps == 2
        assert_same(whole, concat(tracks))
    back = [lost.slice(0, 100), lost.slice(50, 150), lost.slice(150, 250)]  # (a short last piece is joined)
    with pytest.raises(ValueError, match="not after"):
        estimate_pieces(lambda: iter(back), faulty.layout, lambda ts: list(ts))


def test_parquet_writer_failing_at_its_footer_leaves_nothing_behind(tmp_path):
    # The footer is written by close() (a full disk fails there), which a context manager's
    # exit calls on success: the temporary file must go, the old destination stay as it was.
    need_pyarrow()
    dest = tmp_path / "att.parquet"
    dest.write_bytes(b"old")
    w = parquet.ParquetTableWriter(dest, ["t", "x"], [False, False])
    w.write(np.arange(20.0).reshape(10, 2))

    real = w.writer

    class Failing:
        def close(self):
            real.close()
            raise OSError(28, "No space left on device")

    w.writer = Failing()
    with pytest.raises(OSError, match="No space"):
        with w:
            pass
    assert dest.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["att.parquet"]
    assert w.sink.closed
