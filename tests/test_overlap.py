"""Reading ahead and writing behind (io/_overlap.py): order kept, errors where they belong,
nothing published after a failure in a later piece."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import main
from optosphere.errors import InputError
from optosphere.io._overlap import WriteBehind, read_ahead


def test_read_ahead_keeps_order_and_raises_where_the_producer_failed():
    def produce():
        yield from range(5)
        raise InputError("bad piece", path="x.csv", row=7)

    got = []
    with pytest.raises(InputError, match="line 7"):
        for x in read_ahead(produce()):
            got.append(x)
    assert got == [0, 1, 2, 3, 4]  # every item before the error, in order


def test_read_ahead_stopped_early_closes_the_producer():
    closed = threading.Event()

    def produce():
        try:
            for i in range(1000):
                yield i
        finally:
            closed.set()  # the file a reader opened would be closed here

    it = read_ahead(produce())
    assert [next(it) for _ in range(3)] == [0, 1, 2]
    it.close()
    assert closed.wait(5)


def test_read_ahead_produces_no_more_than_depth_items_ahead():
    # Each item a reader has produced is a piece of the log held in memory (and, from the
    # Parquet reader, arrays it cannot fill again): however slow the caller, only ``depth``
    # items are produced beyond the one it has.
    import time

    produced = []

    def produce():
        for i in range(8):
            produced.append(i)
            yield i

    for depth in (1, 2):
        produced.clear()
        for i, x in enumerate(read_ahead(produce(), depth=depth)):
            time.sleep(0.02)  # the caller is slow: the producer has time to run ahead
            assert x == i and len(produced) <= i + 1 + depth


def test_write_behind_writes_in_order_and_reports_the_writers_error():
    seen = []
    w = WriteBehind(seen.append)
    for i in range(20):
        w.put(i)
    w.finish()
    assert seen == list(range(20))

    def fail(x):
        if x == 3:
            raise OSError(28, "No space left on device")
        seen.append(x)

    seen.clear()
    w = WriteBehind(fail)
    with pytest.raises(OSError, match="No space"):
        for i in range(50):
            w.put(i)
        w.finish()
    w.cancel()
    assert seen == [0, 1, 2]  # nothing after the failure is written


def test_write_behind_put_returns_once_the_writer_has_taken_the_item():
    # Each item is a piece's track, whose arrays the estimate uses again once it is written:
    # while the writer is busy with one item, put of the next does not return (depth 1), so
    # the caller holds one item besides the one being written, however slow the writer.
    go = threading.Event()
    written = []

    def blocked(x):
        go.wait(10)
        written.append(x)

    w = WriteBehind(blocked)
    w.put(0)  # taken at once: the writer was idle
    second = threading.Thread(target=w.put, args=(1,))
    second.start()
    second.join(0.2)
    assert second.is_alive()  # the writer is still on 0: put(1) waits
    go.set()
    second.join(10)
    assert not second.is_alive()
    w.finish()
    assert written == [0, 1]


def test_estimate_failing_in_a_later_piece_keeps_the_old_attitude_file(tmp_path):
    """The attitude file is published only when every piece was read, estimated and written:
    a bad row in the last piece (read ahead in a thread) leaves the old file and no
    temporary behind, and the error names the file's line."""
    sim = osp.simulate(osp.Layout.octant(), duration_s=3.0, dt_s=0.005, rounding=True, seed=3)
    log_p, lay_p, out = tmp_path / "log.csv", tmp_path / "layout.toml", tmp_path / "att.csv"
    sim.log.write_csv(log_p)
    sim.layout.to_toml(lay_p)
    out.write_text("t,qw,qx,qy,qz,psi_z_deg,psi_y_deg,psi_x_deg\n")  # an older attitude file
    lines = log_p.read_text().splitlines()
    lines[550] = lines[550].replace(",", ",x", 1)  # line 551, in the fifth piece of 128 rows
    log_p.write_text("\n".join(lines) + "\n")
    status = main(["estimate", str(log_p), "--layout", str(lay_p), "-o", str(out), "--chunk-rows", "128",
                   "--quiet", "--force"])
    assert status == 2
    assert out.read_text() == "t,qw,qx,qy,qz,psi_z_deg,psi_y_deg,psi_x_deg\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["att.csv", "layout.toml", "log.csv"]


def test_estimate_file_to_file_is_the_one_piece_result(tmp_path):
    """Read ahead, estimated, written behind in pieces: the bytes of Track.write of one
    estimate() of the whole log, CSV and (with pyarrow) Parquet."""
    sim = osp.simulate(osp.Layout.octant(), duration_s=4.0, dt_s=0.002, rounding=True, seed=4)
    log_p, lay_p = tmp_path / "log.csv", tmp_path / "layout.toml"
    sim.log.write_csv(log_p)
    sim.layout.to_toml(lay_p)
    log = osp.read_log(log_p, sim.layout)
    osp.estimate(log, sim.layout).write(tmp_path / "whole.csv")
    assert main(["estimate", str(log_p), "--layout", str(lay_p), "-o", str(tmp_path / "att.csv"),
                 "--chunk-rows", "256", "--quiet"]) == 0
    assert (tmp_path / "att.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()
    assert np.isfinite(log.t).all()



def test_estimate_file_to_file_with_a_slow_writer_is_the_one_piece_result(tmp_path, monkeypatch):
    """The arrays of a piece are estimated into again only once its rows are written: with a
    writer that takes its time over each piece (while the estimate runs ahead), the file is
    still the one-piece result (a set released when the writer takes a track, rather than
    when it has written it, is overwritten by the next piece before it is written)."""
    import time

    from optosphere.io import attitude

    sim = osp.simulate(osp.Layout.octant(), duration_s=2.0, dt_s=0.002, seed=5)
    log_p, lay_p = tmp_path / "log.csv", tmp_path / "layout.toml"
    sim.log.write_csv(log_p)
    sim.layout.to_toml(lay_p)
    osp.estimate(osp.read_log(log_p, sim.layout), sim.layout).write(tmp_path / "whole.csv")
    real = attitude.attitude_writer

    def slow_writer(*args, **kwargs):
        w = real(*args, **kwargs)
        write_parts = w.write_parts

        def slow(parts):
            time.sleep(0.02)  # the next piece is estimated meanwhile
            write_parts(parts)

        w.write_parts = slow
        return w

    monkeypatch.setattr(attitude, "attitude_writer", slow_writer)
    assert main(["estimate", str(log_p), "--layout", str(lay_p), "-o", str(tmp_path / "att.csv"),
                 "--chunk-rows", "128", "--quiet"]) == 0
    assert (tmp_path / "att.csv").read_bytes() == (tmp_path / "whole.csv").read_bytes()