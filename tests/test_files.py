"""Sensor logs and attitude files: what real loggers write, and every way it can be wrong."""

import gzip

import numpy as np
import pytest

import optosphere as osp

from optosphere.io import _csv as files
from optosphere.io.attitude import write_attitude


@pytest.fixture(autouse=True, params=["c", "numpy"])
def file_path(request, monkeypatch):
    """Every file test runs on the C file path and on the NumPy reference path."""
    if request.param == "numpy":
        monkeypatch.setattr(files, "_fastio", None)
    elif files._fastio is None:
        pytest.fail("the C extension optosphere._fastio is not built")
    return request.param


L2 = osp.Layout.from_positions([[50.0, 0, 0], [0, 50.0, 0]], names=["a", "b"])
HEADER = "t,a_dx,a_dy,b_dx,b_dy"


def write(tmp_path, text, name="log.csv", raw=False):
    p = tmp_path / name
    data = text if raw else text.encode()
    if name.endswith(".gz"):
        data = gzip.compress(data)
    p.write_bytes(data)
    return p


def test_round_trip_csv_and_gz(tmp_path):
    sim = osp.simulate(osp.Layout.octant(), duration_s=2.0, seed=3, rounding=True)
    for name in ("log.csv", "log.csv.gz"):
        sim.log.write_csv(tmp_path / name)
        back = osp.read_log(tmp_path / name, sim.layout)
        np.testing.assert_array_equal(back.counts, sim.log.counts)
        np.testing.assert_allclose(back.t, sim.log.t, rtol=0, atol=1e-9)
    # Non-integral (simulated, unrounded) counts survive exactly.
    sim = osp.simulate(osp.Layout.octant(), duration_s=1.0, seed=3)
    sim.log.write_csv(tmp_path / "f.csv")
    np.testing.assert_array_equal(osp.read_log(tmp_path / "f.csv", sim.layout).counts, sim.log.counts)


def test_what_microcontrollers_write(tmp_path):
    text = (
        "\ufeff# logger v1.2, 1 kHz\r\n"
        " t , b_dy,a_dx ,a_dy,b_dx,a_squal,temp_C\r\n"
        "0.001,1,2,3,4,50,21.5\r\n"
        "# a comment in the middle\r\n"
        "0.002,,5,6,7,,21.5\r\n"       # b gave no reading (empty cell), squal missing
        "0.003,nan,8,9,NaN,20,21.6\r\n"
        "0.004,-1,-2,,4,0,21.6\r\n"    # a_dy missing: the whole reading of a is missing
        "\r\n"
    )
    log = osp.read_log(write(tmp_path, text, raw=False), L2)
    np.testing.assert_allclose(log.t, [0.001, 0.002, 0.003, 0.004])
    np.testing.assert_array_equal(log.counts[0], [[2, 3], [4, 1]])  # column order is free
    assert np.isnan(log.counts[1, 1]).all() and np.isnan(log.counts[2, 1]).all()
    assert np.isnan(log.counts[3, 0]).all() and not np.isnan(log.counts[3, 1]).any()
    np.testing.assert_array_equal(log.valid, [[1, 1], [1, 0], [1, 0], [0, 1]])
    np.testing.assert_array_equal(log.squal[:, 0], [50, np.nan, 20, 0])
    assert np.isnan(log.squal[:, 1]).all()


@pytest.mark.parametrize(
    "text, words",
    [
        ("t,a_dx,a_dy,b_dx\n0.1,1,2,3\n", ["missing column", "b_dy"]),
        ("t,a_dx,a_dy,b_dx,b_dy,a_dx\n0.1,1,2,3,4,5\n", ["a_dx", "twice"]),
        (HEADER + "\n0.1,1,2,3,4\n0.2,1,x7,3,4\n", ["line 3", "a_dy", "'x7' is not a number"]),
        (HEADER + "\n0.1,1,2,3,4\n0.1,1,2,3,4\n", ["line 3", "t repeats"]),
        (HEADER + "\n0.1,1,2,3,4\n0.2,1,2,3,4\n0.15,1,2,3,4\n", ["line 4", "t goes back"]),
        (HEADER + "\n0.1,1,2,3,4\n,1,2,3,4\n", ["line 3", "column t", "not finite"]),
        (HEADER + "\n0.1,1,2,3,4\n0.2,1,2\n0.3,1,2,3,4\n", ["line 3", "3 fields"]),
        (HEADER + "\n0.1,1,2,3,4\n0.2,1,2,3,4,5\n0.3,1,2,3,4\n", ["line 3", "6 fields"]),
        (HEADER + "\n0.1,1,2,3,4\n" + HEADER + "\n0.2,1,2,3,4\n", ["line 3", "header appears again"]),
        (HEADER + "\n0.1,1,2,inf,4\n", ["line 2", "b_dx", "infinite"]),
        (HEADER + "\n", ["no data rows"]),
        ("", ["empty"]),
        ("# only a comment\n", ["empty"]),
        ("t,,a_dx,a_dy,b_dx,b_dy\n0.1,1,2,3,4,5\n", ["column 2 has no name"]),
        (HEADER + "\n0.1,1,0x1F,3,4\n", ["a_dy", "not a number"]),
    ],
)
def test_bad_logs_name_line_and_column(tmp_path, text, words):
    p = write(tmp_path, text)
    with pytest.raises(osp.InputError) as exc:
        osp.read_log(p, L2)
    msg = str(exc.value)
    assert msg.startswith(str(p)) and "\n" not in msg
    for w in words:
        assert w in msg, msg


def test_a_cut_short_last_line_is_skipped_with_a_warning(tmp_path):
    """A recorder killed (or the power lost) mid-line leaves a last line without newline and with
    fewer fields: it is skipped, with a warning naming it; a whole last line without newline is kept."""
    p = write(tmp_path, HEADER + "\n0.1,1,2,3,4\n0.2,1,2,3,4\n0.3,1,2")
    with pytest.warns(UserWarning, match=r"line 4 was cut short \(no newline, 3 of 5 fields\)"):
        log = osp.read_log(p, L2)
    np.testing.assert_array_equal(log.t, [0.1, 0.2])
    p = write(tmp_path, HEADER + "\n0.1,1,2,3,4\n0.2,1,2,3,4")
    assert len(osp.read_log(p, L2)) == 2


def test_binary_and_damaged_files(tmp_path):
    p = write(tmp_path, b"\x00\x01\x02garbage" * 10, raw=True)
    with pytest.raises(osp.InputError, match="NUL"):
        osp.read_log(p, L2)
    good = gzip.compress((HEADER + "\n0.1,1,2,3,4\n" * 100).encode())
    p = tmp_path / "cut.csv.gz"
    p.write_bytes(good[: len(good) // 2])
    with pytest.raises(osp.InputError, match="cut short"):
        osp.read_log(p, L2)
    p = tmp_path / "plain.csv.gz"
    p.write_bytes(b"t\n1\n")
    with pytest.raises(osp.InputError, match="not gzip"):
        osp.read_log(p, L2)
    with pytest.raises(osp.InputError, match="no such file"):
        osp.read_log(tmp_path / "absent.csv", L2)
    with pytest.raises(osp.InputError, match="directory"):
        osp.read_log(tmp_path, L2)


def test_stray_sensor_columns_warn(tmp_path):
    p = write(tmp_path, "t,a_dx,a_dy,b_dx,b_dy,c_dx,c_dy\n0.1,1,2,3,4,5,6\n")
    with pytest.warns(UserWarning, match="sensor.*c.*not in the layout"):
        log = osp.read_log(p, L2)
    assert log.counts.shape == (1, 2, 2)


def test_log_from_arrays_validates():
    with pytest.raises(osp.InputError, match="increase strictly"):
        osp.Log([0.0, 0.0], np.zeros((2, 2, 2)))
    with pytest.raises(osp.InputError, match="shape"):
        osp.Log([0.0, 1.0], np.zeros((2, 2, 3)))
    log = osp.Log([0.0, 1.0], [[[1, np.nan], [2, 3]], [[4, 5], [6, 7]]])
    assert np.isnan(log.counts[0, 0]).all()  # half a reading is no reading


def test_attitude_files(tmp_path):
    p = write(tmp_path, "t,qw,qx,qy,qz\n0.1,-1,0,0,0\n0.2,0.7071067811865476,0.7071067811865476,0,0\n")
    t, q = osp.read_attitude(p)
    np.testing.assert_allclose(q, [[1, 0, 0, 0], [2**-0.5, 2**-0.5, 0, 0]])
    p = write(tmp_path, "t,qw,qx,qy,qz\n0.1,1,0,0,0\n0.2,0.9,0,0,0\n", name="bad.csv")
    with pytest.raises(osp.InputError, match=r"line 3.*unit length"):
        osp.read_attitude(p)


def test_formatting_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    data = np.column_stack([np.cumsum(rng.uniform(0.001, 1, 1000)), rng.standard_normal((1000, 3)),
                            rng.integers(-40000, 40000, 1000)])
    data[5, 1] = np.nan
    data[7, 2] = -0.0
    files.write_csv(tmp_path / "x.csv", ["t", "a", "b", "c", "n"], data, [9, 15, files.EXACT, 12, 0])
    text = (tmp_path / "x.csv").read_text().splitlines()
    assert text[6].split(",")[1] == ""  # NaN -> empty cell
    back = files._read_table(tmp_path / "x.csv", None, []).data
    np.testing.assert_array_equal(back[:, 2], data[:, 2])  # 17 significant digits: exact
    np.testing.assert_allclose(back[:, 1], data[:, 1], atol=5e-16, equal_nan=True)
    np.testing.assert_allclose(back[:, 0], data[:, 0], atol=5e-10)
    np.testing.assert_array_equal(back[:, 4], data[:, 4])


def test_written_files_are_whole_or_absent(tmp_path, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(files, "_format_rows", boom)
    with pytest.raises(RuntimeError):
        files.write_csv(tmp_path / "out.csv", ["a"], np.zeros((3, 1)))
    assert list(tmp_path.iterdir()) == []


def test_more_logger_habits(tmp_path):
    # A printf loop leaves a comma at the end of every line; CR-only line ends; "-nan".
    p = write(tmp_path, HEADER + ",\n0.1,1,2,3,4,\n0.2,-nan,2,3,4,\n")
    log = osp.read_log(p, L2)
    np.testing.assert_array_equal(log.counts[0], [[1, 2], [3, 4]])
    assert np.isnan(log.counts[1, 0]).all()
    p = write(tmp_path, (HEADER + "\r0.1,1,2,3,4\r0.2,5,6,7,8\r"), name="cr.csv")
    np.testing.assert_array_equal(osp.read_log(p, L2).counts[:, 0, 0], [1, 5])


@pytest.mark.parametrize(
    "text, words",
    [
        ("t;a_dx;a_dy;b_dx;b_dy\n0.1;1;2;3;4\n", ["semicolons", "comma-separated"]),
        (HEADER + "\n0.1,1,2,3," + "9" * 80 + "\n", ["line 2", "b_dy", "beyond any sensor's 32-bit register"]),
        (HEADER + "\n0.1,1,2,3," + "9" * 600 + "\n", ["line 2", "b_dy"]),  # C: too long; NumPy: inf
        (HEADER + "\n0.1,1e300,2,3,4\n", ["line 2", "a_dx", "beyond any sensor's 32-bit register"]),
        (HEADER + "\n0.1,1,2,3,4\n0.05,1,2,3,4\n", ["t goes back (0.05 after 0.1)"]),
    ],
)
def test_more_bad_logs(tmp_path, text, words):
    with pytest.raises(osp.InputError) as exc:
        osp.read_log(write(tmp_path, text), L2)
    for w in words:
        assert w in str(exc.value), str(exc.value)


def test_log_from_a_pipe(tmp_path):
    # The file is read once, so a FIFO (a shell's <(...)) works.
    import os
    import threading

    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    writer = threading.Thread(target=lambda: fifo.write_text(HEADER + "\n0.1,1,2,3,4\n"))
    writer.start()
    log = osp.read_log(fifo, L2)
    writer.join()
    assert log.counts.shape == (1, 2, 2)


def test_fixed_decimals_round_as_printf(tmp_path, file_path):
    # The C writer used to scale by 10^d in floating point and round that: the last digit
    # differed from printf in 4-52 % of values (issue 14 item 12).  printf rounds the exact
    # binary value, ties to even.
    rng = np.random.default_rng(12)
    cases = {9: np.r_[rng.uniform(0, 1e5, 3000), 1.7e9 + rng.uniform(0, 1e6, 3000)],
             15: rng.uniform(-1, 1, 3000), 12: rng.uniform(-180, 180, 3000),
             0: np.r_[np.arange(-20, 20) + 0.5, rng.uniform(-1e6, 1e6, 500)],
             3: np.arange(-400, 400) / 16.0}  # exact ties at the last decimal
    for d, vals in cases.items():
        def unsigned_zero(w):  # the C writer writes no "-0.000"; this test is about rounding
            return w[1:] if w.startswith("-") and not w.strip("-0.") else w

        text = [unsigned_zero(w) for w in files._format_rows(vals[:, None], [d]).decode().splitlines()]
        assert text == [unsigned_zero(f"%.{d}f" % v) for v in vals], f"decimals {d}"


def test_exact_columns_read_back_epoch_time_stamps(tmp_path, file_path):
    # Epoch time stamps (1.7e9 s) written by the attitude and log writers read back to the
    # same double: the attitude file of a log serves as its reference (issue 14 item 12).
    t = 1.7e9 + np.cumsum(np.full(3000, 0.001))
    q = np.tile([1.0, 0, 0, 0], (len(t), 1))
    write_attitude(tmp_path / "att.csv", t, q, np.zeros((len(t), 3)))
    t_back, _ = osp.read_attitude(tmp_path / "att.csv")
    np.testing.assert_array_equal(t_back, t)
    log = osp.Log(t, np.ones((len(t), 2, 2)), names=["a", "b"])
    log.write_csv(tmp_path / "log.csv")
    np.testing.assert_array_equal(osp.read_log(tmp_path / "log.csv", L2).t, t)
    # The shortest such text: no more significant digits than Python's repr, whose
    # shortest-round-trip property is the reference; values of every magnitude.
    rng = np.random.default_rng(3)
    x = np.r_[t[:500], np.arange(2000) * 0.001, rng.standard_normal(2000) * 10.0 ** rng.integers(-20, 20, 2000),
              -0.0, 1e300, 2.0**53 + 2]
    cells = files._format_rows(x[:, None], [files.EXACT]).decode().splitlines()
    back = np.array([float(c) for c in cells])
    assert np.array_equal(back.view(np.int64), x.view(np.int64))  # bit for bit, -0 included

    def digits(s):
        return len(s.lower().lstrip("-").split("e")[0].replace(".", "").strip("0"))

    assert [c for c, v in zip(cells, x) if digits(c) > digits(repr(float(v)))] == []


def test_attitude_files_with_unsolved_rows_read_back(tmp_path):
    # Track.write leaves an unsolved row's attitude empty (docs/conventions.md §3.3); before,
    # read_attitude refused the file it had written ("not unit length (|q| = nan)").
    from optosphere.estimation.track import FLAG_UNSOLVED

    sim = osp.simulate(duration_s=2.0, seed=3)
    c = np.array(sim.log.counts)
    c[40:43, 1:] = np.nan  # one sensor only: those rows cannot be solved
    track = osp.estimate(osp.Log(sim.t, c, names=sim.layout.names), sim.layout, monitor=False)
    unsolved = (track.flags & FLAG_UNSOLVED) != 0
    assert unsolved.sum() == 3
    for name in ("att.csv", "att.csv.gz"):
        track.write(tmp_path / name)
        t, q = osp.read_attitude(tmp_path / name)
        np.testing.assert_array_equal(t, track.t)
        assert np.isnan(q[unsolved]).all() and np.isfinite(q[~unsolved]).all()
        np.testing.assert_allclose(q[~unsolved], track.quat[~unsolved], rtol=0, atol=1e-14)
    # As a reference, the intervals next to an unsolved row have no increment; the rest
    # calibrates as before.
    ref = osp.calibrate_report(sim.log, sim.layout, reference=tmp_path / "att.csv", robust=False)
    full = osp.calibrate_report(sim.log, sim.layout, reference=(sim.t, track.quat), robust=False)
    assert np.isfinite(ref.misalignment_deg).all() and np.isfinite(ref.sigma_misalignment_deg).all()
    np.testing.assert_allclose(ref.misalignment_deg, full.misalignment_deg, rtol=0, atol=1e-9)
    # Half a quaternion is still an error that names the line.
    p = write(tmp_path, "t,qw,qx,qy,qz\n0.1,1,0,0,0\n0.2,,0,0,0\n", name="half.csv")
    with pytest.raises(osp.InputError, match=r"line 3, column qw.*1 of its 4 cells empty"):
        osp.read_attitude(p)


def test_decimal_text_reads_as_the_double_python_reads(tmp_path):
    """The C parser's inline decimal path (digits over a power of ten) gives, bit for bit, the
    correctly rounded double (Python's float, strtod): short and long decimals, signs, the
    edges of its exact range (2^53, 18 digits) and the forms it hands to strtod."""
    rng = np.random.default_rng(7)
    cells = [repr(float(x)) for x in rng.uniform(-1e4, 1e4, 400)]
    cells += [f"{x:.{k}f}" for x, k in zip(rng.uniform(0, 4000, 400), rng.integers(0, 13, 400))]
    cells += [repr(float(x)) for x in rng.random(300) * 10.0 ** rng.integers(-5, 17, 300)]
    cells += ["0.30000000000000004", "1700000000.000123", "-0.0", "0.0", "9007199254740993.0",
              "9007199254740992.5", "123456789012345678.5", "0.123456789012345678", ".5", "5.", "+1.25",
              "1e5", "0.1e1", "-7", "000.0100"] * 3
    cells = cells[: len(cells) // 5 * 5]
    rows = [cells[i:i + 5] for i in range(0, len(cells), 5)]
    p = write(tmp_path, "a,b,c,d,e\n" + "\n".join(",".join(r) for r in rows) + "\n")
    back = files._read_table(p, None, []).data
    want = np.array([[float(c) for c in r] for r in rows])
    assert np.array_equal(back.view(np.int64), want.view(np.int64))  # the same bits, -0.0 included


def test_csv_writer_failing_at_its_last_flush_leaves_nothing_behind(tmp_path):
    # The last buffered bytes are written by close() (a full disk fails there), which a
    # context manager's exit calls on success: the temporary file must go, the old destination
    # stay as it was (the Parquet writer's twin: tests/test_stream_parquet.py).
    dest = tmp_path / "att.csv"
    dest.write_bytes(b"old")
    w = files.CsvTableWriter(dest, ["t", "x"], [3, 3])
    w.write(np.arange(20.0).reshape(10, 2))
    real = w.raw

    class Failing:
        def __getattr__(self, name):
            return getattr(real, name)

        def close(self):
            real.close()
            raise OSError(28, "No space left on device")

    if w.f is w.raw:
        w.f = Failing()
    w.raw = Failing()
    with pytest.raises(OSError, match="No space"):
        with w:
            pass
    assert dest.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["att.csv"]
