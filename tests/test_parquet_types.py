"""Parquet tables written in pieces: a column's type never depends on the pieces (review:
an attitude typed from its first piece lost the run when a later piece exceeded int32)."""

from __future__ import annotations

import os
import threading

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import main
from optosphere.io import parquet
from optosphere.io.attitude import attitude_writer, read_attitude_columns
from optosphere.simulation.faults import Fault

EXTRA = ["n_sensors", "flags", "chi2", "chi2_dof", "excluded"]
DECIMALS = [0, 0, 6, 0, 0]


def need_pyarrow():
    """pyarrow is the optional extra 'parquet': a user without it skips, CI (test extra) must run."""
    if not parquet.available():
        if os.environ.get("CI") == "true":
            pytest.fail("pyarrow is missing in CI: the test extra installs it")
        pytest.skip('pyarrow is not installed (pip install "optosphere[parquet]")')


def attitude_parts(t, excluded, flags=None):
    """The column blocks of an attitude with the monitor's columns, as a Track gives them
    (integer arrays for the integer columns)."""
    n = len(t)
    return [np.asarray(t, float), np.tile([1.0, 0, 0, 0], (n, 1)), np.zeros((n, 3)), np.full(n, 32, np.int64),
            np.zeros(n, np.int64) if flags is None else flags, np.ones(n), np.full(n, 59, np.int64),
            np.asarray(excluded, np.int64)]


def write_pieces(path, t, excluded, piece):
    with attitude_writer(path, EXTRA, DECIMALS) as w:
        for s in range(0, len(t), piece):
            w.write_parts(attitude_parts(t[s:s + piece], excluded[s:s + piece]))


@pytest.mark.parametrize("piece", [4, 7, 20])
def test_sensor_32_first_excluded_in_a_later_piece_round_trips(tmp_path, piece):
    # A 32-sensor layout: bit 31 (sensor 32) is 2^31, beyond int32.  It is first set in a later
    # piece than the first; the file used to be refused there (the first piece made the column
    # int32), the whole run's output lost.
    need_pyarrow()
    import pyarrow.parquet as pq

    t = np.arange(20) * 0.001
    excluded = np.zeros(20, np.int64)
    excluded[9:14] = 1 << 31
    excluded[14:] = (1 << 31) | (1 << 30) | 1
    write_pieces(tmp_path / "pieces.parquet", t, excluded, piece)
    write_pieces(tmp_path / "one.parquet", t, excluded, len(t))
    got = pq.read_table(tmp_path / "pieces.parquet")
    assert got.column("excluded").to_pylist() == excluded.tolist()
    # The file's schema and values are those of the same rows in one piece.
    one = pq.read_table(tmp_path / "one.parquet")
    assert got.schema == one.schema and got.equals(one)
    # Read back as the package reads attitude files (float64: exact below 2^53).
    tt, _, extra = read_attitude_columns(tmp_path / "pieces.parquet", optional=("excluded",))
    np.testing.assert_array_equal(tt, t)
    np.testing.assert_array_equal(extra["excluded"], excluded.astype(float))


def test_attitude_schema_depends_on_neither_pieces_nor_values(tmp_path):
    # The integer columns' types are fixed before the first row: the same for any values (a
    # layout of 8 sensors excluding none, of 32 excluding sensor 32) and for no rows at all.
    need_pyarrow()
    import pyarrow.parquet as pq

    t = np.arange(6) * 0.01
    write_pieces(tmp_path / "none.parquet", t, np.zeros(6, np.int64), 2)
    write_pieces(tmp_path / "big.parquet", t, np.full(6, 1 << 31), 6)
    with attitude_writer(tmp_path / "empty.parquet", EXTRA, DECIMALS):
        pass
    schemas = [pq.read_schema(tmp_path / f"{n}.parquet") for n in ("none", "big", "empty")]
    assert schemas[0] == schemas[1] == schemas[2]
    assert str(schemas[0].field("excluded").type) == "int64" and str(schemas[0].field("flags").type) == "int32"
    # write_attitude (the whole table at once, as floats) writes the same schema.
    rows = np.column_stack([t, np.tile([1.0, 0, 0, 0], (6, 1)), np.zeros((6, 3))])
    extra = np.column_stack([np.full(6, 8), np.zeros(6), np.ones(6), np.full(6, 13), np.zeros(6)])
    osp.io.write_attitude(tmp_path / "whole.parquet", rows[:, 0], rows[:, 1:5], rows[:, 5:8], EXTRA, extra, DECIMALS)
    assert pq.read_schema(tmp_path / "whole.parquet") == schemas[0]


def test_cli_estimate_of_32_sensors_in_pieces_to_parquet(tmp_path):
    # End to end: a 32-sensor layout (the NumPy engine) whose sensor 32 sticks half-way
    # through the log; estimated in pieces of 100 rows into a Parquet file, the exclusion of
    # sensor 32 (bit 31) first appears in the third piece.
    need_pyarrow()
    import pyarrow.parquet as pq

    rng = np.random.default_rng(31)
    r = rng.standard_normal((32, 3))
    layout = osp.Layout.from_positions(100.0 * r / np.linalg.norm(r, axis=1)[:, None])
    sim = osp.simulate(layout, duration_s=4.0, dt_s=0.01, rounding=False, seed=7,
                       faults=[Fault("stuck", ("s32",), 2.0, 1.5)])
    layout.to_toml(tmp_path / "layout.toml")
    sim.log.write_csv(tmp_path / "log.csv")
    whole = osp.estimate(sim.log, layout)
    first = int(np.argmax(whole.excluded != 0))
    assert first >= 100 and whole.excluded[first] >> 31 & 1  # the case: bit 31, not in the first piece
    for name, rows in (("att.parquet", "100"), ("one.parquet", "100000")):
        assert main(["estimate", str(tmp_path / "log.csv"), "--layout", str(tmp_path / "layout.toml"), "--out",
                     str(tmp_path / name), "--chunk-rows", rows, "--quiet"]) == 0
    got = pq.read_table(tmp_path / "att.parquet")
    np.testing.assert_array_equal(got.column("excluded").to_numpy(), whole.excluded)
    assert got.equals(pq.read_table(tmp_path / "one.parquet"))


def test_log_with_a_count_of_2_31_in_a_later_row_group(tmp_path, monkeypatch):
    # A count of +2^31 is within a log's range (|count| <= MAX_COUNT) but not int32's.  A log is
    # written in row groups: its columns are typed from the whole table, not from the first
    # row group (which made the later one fail).
    need_pyarrow()
    import pyarrow.parquet as pq

    monkeypatch.setattr(parquet, "ROW_GROUP_ROWS", 8)
    t = np.arange(20) * 0.01
    counts = np.zeros((20, 1, 2))
    counts[15, 0, 0] = 2.0**31
    counts[3, 0, 1] = -7
    log = osp.io.Log(t, counts, names=("s1",))
    log.write(tmp_path / "log.parquet")
    table = pq.read_table(tmp_path / "log.parquet")
    assert table.num_rows == 20 and str(table.schema.field("s1_dx").type) == "int64"
    assert str(table.schema.field("s1_dy").type) == "int32"
    assert table.column("s1_dx").to_pylist()[15] == 2**31 and table.column("s1_dy").to_pylist()[3] == -7


def big_table_csv(path, n=300_000):
    """A table of more rows than convert's pieces (CHUNK_ROWS): whole counts, then in the last
    piece a count of 2^31 (beyond int32) and a fraction in another integer column."""
    dx = np.zeros(n)
    dx[n - 10] = 2.0**31
    dy = np.ones(n)
    dy[n - 5] = 0.5
    np.savetxt(path, np.column_stack([np.arange(n) * 0.001, dx, dy]), delimiter=",", fmt=["%.3f", "%.0f", "%.1f"],
               header="t,s1_dx,s1_dy", comments="")
    return dx, dy


def test_convert_in_pieces_types_columns_as_one_piece(tmp_path):
    need_pyarrow()
    import pyarrow.parquet as pq

    from optosphere.io._tables import CHUNK_ROWS

    dx, dy = big_table_csv(tmp_path / "log.csv")
    assert len(dx) > CHUNK_ROWS and np.flatnonzero(dx)[0] > CHUNK_ROWS and np.flatnonzero(dy != 1)[0] > CHUNK_ROWS
    assert main(["convert", str(tmp_path / "log.csv"), str(tmp_path / "log.parquet"), "--quiet"]) == 0
    table = pq.read_table(tmp_path / "log.parquet")
    # The types one piece gives: int64 for the count beyond int32, float64 for the fraction.
    assert str(table.schema.field("s1_dx").type) == "int64" and str(table.schema.field("s1_dy").type) == "double"
    np.testing.assert_array_equal(table.column("s1_dx").to_numpy(), dx)
    np.testing.assert_array_equal(table.column("s1_dy").to_numpy(), dy)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="named pipes (os.mkfifo) are POSIX only")
def test_convert_from_a_pipe_names_the_value_that_does_not_fit(tmp_path, capsys):
    # A pipe cannot be read again with the type the column needs: exit 2, one line naming the
    # file, the line (as in the table's CSV form) and the column; nothing written.
    need_pyarrow()
    big_table_csv(tmp_path / "log.csv")
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)

    def feed():
        # With a comment line after the header, as Log.write puts the motion model there: the
        # error names IN's own line (review: it named OUT and the line of OUT's CSV form).
        header, rest = (tmp_path / "log.csv").read_bytes().split(b"\n", 1)
        with open(fifo, "wb") as f:
            f.write(header + b"\n# motion_model: fixed-axis\n" + rest)

    th = threading.Thread(target=feed, daemon=True)
    th.start()
    assert main(["convert", str(fifo), str(tmp_path / "out.parquet"), "--quiet"]) == 2
    th.join(timeout=20)
    err = capsys.readouterr().err.strip().splitlines()
    # Data row 299 990 (0-based) is line 299 993 of the pipe (header = line 1, then the comment).
    assert len(err) == 1 and f"{fifo}: line 299993, column s1_dx: 2147483648 is beyond" in err[0], err
    assert not (tmp_path / "out.parquet").exists()


def test_missing_value_names_the_first_row_at_fault(tmp_path):
    # Task of review: the error named the column only.  Rows are named as in every error
    # about a Parquet table: by the line in the file's CSV form (header = line 1).
    need_pyarrow()
    with pytest.raises(parquet.MissingValue) as exc:
        parquet.write_table(tmp_path / "bad.parquet", ["t", "x"], np.array([[1.0, 2.0], [2.0, 3.0], [np.nan, 4.0],
                                                                           [np.nan, 5.0]]), required=[True, False])
    assert exc.value.row == 4 and exc.value.field == "t" and "line 4, column t:" in str(exc.value)
    assert not (tmp_path / "bad.parquet").exists()
    # In a later piece: counted from the file's first row.
    t = np.arange(12) * 0.01
    with pytest.raises(parquet.MissingValue) as exc:
        with attitude_writer(tmp_path / "att.parquet", EXTRA, DECIMALS) as w:
            w.write_parts(attitude_parts(t[:5], np.zeros(5)))
            parts = attitude_parts(t[5:], np.zeros(7))
            parts[0][3] = np.nan  # the 9th row's t
            w.write_parts(parts)
    assert exc.value.row == 10 and "line 10, column t:" in str(exc.value)
    assert not (tmp_path / "att.parquet").exists()
