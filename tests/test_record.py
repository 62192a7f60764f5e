"""End to end: the emulator streams through TCP and a pty, ``record`` writes the recording, with every
kind of link fault; ``replay`` gives the same files; ``kill -9`` leaves every file readable; bad
input exits 2 with one line and writes nothing."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import main
from optosphere.io import link
from optosphere.io.attitude import read_attitude
from optosphere.io.recorder import OUTPUTS, read_events
from optosphere.simulation.emulator import Emulator, LinkFaults, PtyLink, TcpLink

pytest.importorskip("serial")

ALL_FAULTS = LinkFaults(drop=0.03, flip=0.02, garbage=0.01, truncate=0.01, disconnect_every_s=0.4, down_frames=7, seed=11)


def _emulator(duration_s=1.2, dt=0.002, faults=ALL_FAULTS, seed=4):
    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=duration_s, dt_s=dt, seed=seed, rounding=True, motion_kind="smooth")
    return sim, Emulator(sim.log, sim.layout, faults)


def _serve(emu, lnk, realtime=False, stop=None):
    def go():
        try:
            emu.stream(lnk, realtime=realtime, stop=stop)
        finally:
            lnk.finish(0.3) if isinstance(lnk, TcpLink) else lnk.finish()

    th = threading.Thread(target=go, daemon=True)
    th.start()
    return th


def _check_recording(rec: Path, emu: Emulator, layout_path: Path, n_disconnects: int):
    layout = osp.Layout.from_toml(layout_path)
    e = emu.instrument_log
    r = osp.read_log(rec / "log.csv", layout)
    idx = np.searchsorted(e.t, r.t)
    assert np.array_equal(e.t[idx], r.t), "every recorded row is a row of the instrument"
    # Row for row where the frame before was received too; after a loss the row holds the lost
    # frames' counts (running totals), so the cumulative counts agree exactly everywhere.
    after = np.concatenate([[idx[0] == 0], np.diff(idx) == 1])
    assert np.array_equal(e.counts[idx[after]], r.counts[after], equal_nan=True)
    assert np.array_equal(e.squal[idx[after]], r.squal[after], equal_nan=True)
    assert np.array_equal(np.nancumsum(e.counts, 0)[idx], np.nancumsum(r.counts, 0))
    s = json.loads((rec / "summary.json").read_text())
    missing = len(e) - len(r)
    assert s["lost"] == missing and s["rows"] == len(r) and s["complete"], "every lost frame reported"
    assert s["reconnects"] == n_disconnects and s["queue_dropped_bytes"] == 0
    # Nothing was lost that no fault explains (a fault may cost a neighbour too: a flipped delimiter).
    hit = {seq for seq, _ in emu.fault_log}
    unexplained = [k for k in set(range(len(e))) - set(idx.tolist()) if not ({k, k + 1} & hit)]
    assert not unexplained, unexplained[:10]
    kinds = {k for _, k in emu.fault_log}
    assert kinds == {"drop", "flip", "garbage", "truncate", "down"}
    assert s["crc_errors"] + s["cobs_errors"] + s["format_errors"] > 0
    gaps = (rec / "gaps.csv").read_text().splitlines()[1:]
    assert sum(int(g.split(",")[2]) for g in gaps) == missing
    assert sum(g.endswith(",reconnect") for g in gaps) == n_disconnects
    t_att, q = read_attitude(rec / "attitude.csv")
    assert np.array_equal(t_att, r.t)
    return s


def _record(capsys, source, layout_path, out, *extra):
    status = main(["record", source, "--layout", str(layout_path), "--out", str(out), "--quiet", *extra])
    cap = capsys.readouterr()
    return status, cap


def test_record_over_tcp_with_every_link_fault_and_replay_gives_the_same_files(tmp_path, capsys):
    sim, emu = _emulator()
    lp = tmp_path / "layout.toml"
    sim.layout.to_toml(lp)
    lnk = TcpLink("127.0.0.1", 0)
    th = _serve(emu, lnk)
    status, cap = _record(capsys, lnk.url, lp, tmp_path / "rec", "--idle-exit", "0.7")
    th.join(10)
    assert status == 0, cap.err
    n_down = sum(1 for i, (s, k) in enumerate(sorted(emu.fault_log)) if k == "down"
                 and (i == 0 or sorted(emu.fault_log)[i - 1] != (s - 1, "down")))
    summary = _check_recording(tmp_path / "rec", emu, lp, n_down)
    assert f"lost {summary['lost']}" in cap.out
    assert main(["replay", str(tmp_path / "rec" / "raw.bin"), "--layout", str(lp), "--out", str(tmp_path / "rep")]) == 0
    for name in OUTPUTS:
        assert (tmp_path / "rep" / name).read_bytes() == (tmp_path / "rec" / name).read_bytes(), name


def test_record_through_a_pty_with_every_link_fault(tmp_path, capsys):
    sim, emu = _emulator(seed=5)
    lp = tmp_path / "layout.toml"
    sim.layout.to_toml(lp)
    lnk = PtyLink(tmp_path / "ttyEMU")
    th = _serve(emu, lnk)
    status, cap = _record(capsys, str(tmp_path / "ttyEMU"), lp, tmp_path / "rec", "--idle-exit", "1.0")
    th.join(10)
    assert status == 0, cap.err
    n_down = len({s - k for k, (s, kind) in enumerate(sorted(x for x in emu.fault_log if x[1] == "down"))})
    _check_recording(tmp_path / "rec", emu, lp, n_down)


def test_kill_9_mid_stream_leaves_every_file_readable(tmp_path, capsys):
    sim, emu = _emulator(duration_s=60, dt=0.002, faults=LinkFaults())
    lp = tmp_path / "layout.toml"
    sim.layout.to_toml(lp)
    lnk = TcpLink("127.0.0.1", 0)
    stop = threading.Event()
    th = _serve(emu, lnk, realtime=True, stop=stop)
    a, b = tmp_path / "A", tmp_path / "B"
    proc = subprocess.Popen([sys.executable, "-m", "optosphere", "record", lnk.url, "--layout", str(lp), "--out", str(a),
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and proc.poll() is None:
            log = a / "log.csv"
            if log.exists() and log.stat().st_size > 20000 and (a / "summary.json").exists():
                break
            time.sleep(0.05)
        assert proc.poll() is None, proc.communicate()
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(10)
    finally:
        if proc.poll() is None:
            proc.kill()
    # A new recording into another folder, from the same (still streaming) instrument, ended
    # by Ctrl-C (SIGINT): cleanly, with its summary.
    proc = subprocess.Popen([sys.executable, "-m", "optosphere", "record", lnk.url, "--layout", str(lp), "--out", str(b),
                             "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and proc.poll() is None and not (b / "log.csv").exists():
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    stop.set()
    th.join(10)
    assert proc.returncode == 0, err
    sb = json.loads((b / "summary.json").read_text())
    assert sb["joined_at_seq"] is not None and sb["rows"] > 0 and sb["complete"] is True
    assert f"{sb['rows']} rows of 8 sensors" in out
    # estimate on the first folder, and every one of its files reads.
    assert main(["estimate", str(a / "log.csv"), "--layout", str(a / "layout.toml"), "--out", str(tmp_path / "att.csv"),
                 "--quiet"]) == 0
    capsys.readouterr()
    layout = osp.Layout.from_toml(a / "layout.toml")
    with _maybe_warns():
        log = osp.read_log(a / "log.csv", layout)
        t_att, _ = read_attitude(a / "attitude.csv")
    assert len(log) > 50 and np.all(np.isin(t_att, log.t) | (t_att > log.t[-1]))
    s = json.loads((a / "summary.json").read_text())
    assert s["complete"] is False and s["frames"] > 0
    ev = read_events(a / "raw-events.csv")
    assert ev[0][2] == "connect"
    assert (a / "gaps.csv").exists() is False or (a / "gaps.csv").read_text().startswith("t,seq")
    e = emu.instrument_log
    idx = np.searchsorted(e.t, log.t)
    assert np.array_equal(e.t[idx], log.t) and np.array_equal(e.counts[idx], log.counts, equal_nan=True)
    # The raw capture of the killed recording replays into the log it had (and maybe a little more).
    assert main(["replay", str(a / "raw.bin"), "--layout", str(lp), "--out", str(tmp_path / "R"), "--quiet"]) == 0
    rep = osp.read_log(tmp_path / "R" / "log.csv", layout)
    # At most the last second is missing from the log (it is flushed every 50 ms, synced every 0.5 s).
    assert np.array_equal(rep.t[: len(log)], log.t) and rep.t[-1] - log.t[-1] <= 1.0


class _maybe_warns:
    """A partial last line may or may not be there after a kill: either way it reads."""

    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings(record=True)
        self.caught = self._w.__enter__()
        warnings.simplefilter("always")
        return self

    def __exit__(self, *exc):
        self._w.__exit__(*exc)
        for w in self.caught:
            assert "cut short" in str(w.message), w.message
        return False


@pytest.mark.parametrize("case", ["no_port", "version", "count", "layout_id", "not_empty", "no_header"])
def test_bad_input_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys, case):
    lp = tmp_path / "layout.toml"
    osp.Layout.octant().to_toml(lp)
    out = tmp_path / "rec"
    if case == "no_port":
        status, cap = _record(capsys, str(tmp_path / "ttyNONE"), lp, out)
        assert status == 2 and "cannot open" in cap.err
        assert not out.exists()
        return
    if case == "not_empty":
        out.mkdir()
        (out / "log.csv").write_text("precious\n")
        status, cap = _record(capsys, "socket://127.0.0.1:9", lp, out)
        assert status == 2 and "already has files" in cap.err
        assert (out / "log.csv").read_text() == "precious\n"
        return
    names = [f"s{i + 1}" for i in range(8)]
    hdr = {"version": link.encode_header(8, 50_000, link.layout_id(names), 1, 0, version=2),
           "count": link.encode_header(6, 50_000, 0, 1, 0),
           "layout_id": link.encode_header(8, 50_000, link.layout_id(names[::-1]), 1, 0),
           "no_header": bytes(range(1, 200)) * 5}[case]
    lnk = TcpLink("127.0.0.1", 0)

    def serve():
        try:
            lnk.accept()
            lnk.write(b"\x00" + hdr * 3)
            time.sleep(1.0)
        except Exception:
            pass
        lnk.finish(0.0)

    th = threading.Thread(target=serve, daemon=True)
    th.start()
    status, cap = _record(capsys, lnk.url, lp, out, "--header-timeout", "0.5")
    th.join(5)
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert status == 2 and len(lines) == 1, cap.err
    assert lines[0].startswith("optosphere record: error:")
    assert {"version": "protocol version 2", "count": "reports 6 sensors", "layout_id": "layout identifier",
            "no_header": "no header frame"}[case] in lines[0]
    assert not out.exists()


def test_the_port_reader_drops_and_counts_rather_than_wait_for_the_disk():
    """Nobody takes from the queue (a stalled disk): the reader keeps reading the port, drops what
    does not fit in its bound, counts it and reports the drop as an event."""
    from optosphere.io.recorder import PortReader

    class Port:
        def __init__(self):
            self.reads = 0

        def read(self, n):
            self.reads += 1
            return bytes(1000) if self.reads <= 50 else b""

        def close(self):
            pass

    port = Port()
    r = PortReader(port, "fake://", max_queued_bytes=10_000)
    r.start()
    t_end = time.monotonic() + 10
    while port.reads <= 50 and time.monotonic() < t_end:
        time.sleep(0.01)
    r.stop_event.set()
    r.join(5)
    items = []
    while not r.q.empty():
        items.append(r.q.get_nowait())
    data = sum(len(v) for k, _, v in items if k == "data")
    drops = sum(v for k, _, v in items if k == "drop")
    assert data == 10_000 and r.dropped == drops == 40_000
