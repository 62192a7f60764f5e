"""The habits of every command (docs/conventions.md §4): inputs are never destroyed, results on
stdout and the rest on stderr, '-' both ways, -o/-q/-v/-V, help for every argument, one prefix."""

import argparse
import os
import subprocess
import sys

import numpy as np
import pytest

import optosphere as osp
from optosphere.cli import COMMANDS, build_parser, main


def run(args, capsys):
    status = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return status, out, err


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("conv")
    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=2.0, seed=2)
    layout.to_toml(d / "layout.toml")
    sim.log.write_csv(d / "log.csv")
    osp.io.attitude.write_attitude(d / "truth.csv", sim.t, sim.quat, sim.euler_deg)
    return d


def _same_file_spellings(d):
    (d / "sub").mkdir(exist_ok=True)
    link = d / "link.csv"
    if not link.exists():
        link.symlink_to(d / "log.csv")
    hard = d / "hard.csv"
    if not hard.exists():
        os.link(d / "log.csv", hard)
    return [d / "log.csv", f"{d}/./log.csv", f"{d}/sub/../log.csv", link, hard]


def test_an_output_that_is_an_input_is_refused_and_the_input_left_byte_identical(run_dir, capsys, monkeypatch):
    d = run_dir
    before = (d / "log.csv").read_bytes()
    layout_before = (d / "layout.toml").read_bytes()
    for out in _same_file_spellings(d):
        for force in ([], ["--force"]):  # --force never lets an output replace an input
            status, _, err = run(["estimate", d / "log.csv", "--layout", d / "layout.toml", "-o", out, *force], capsys)
            assert status == 2 and "input" in err and len(err.strip().splitlines()) == 1, (out, err)
    monkeypatch.chdir(d)  # the same file through a relative spelling
    status, _, err = run(["estimate", "log.csv", "--layout", "layout.toml", "-o", "./log.csv"], capsys)
    assert status == 2 and "destroy the input" in err
    status, _, err = run(["calibrate", "log.csv", "--layout", "layout.toml", "-o", "layout.toml"], capsys)
    assert status == 2 and "destroy the input" in err
    status, _, err = run(["simulate", "--layout", "layout.toml", "-o", ".", "--duration", "0.1"], capsys)
    assert status == 2 and "layout.toml" in err
    assert (d / "log.csv").read_bytes() == before and (d / "layout.toml").read_bytes() == layout_before


def test_replacing_a_file_of_another_kind_needs_force(run_dir, tmp_path, capsys):
    d = run_dir
    other = tmp_path / "raw.csv"
    other.write_bytes((d / "log.csv").read_bytes())  # another log, not an input of this run
    args = ["estimate", d / "log.csv", "--layout", d / "layout.toml", "-o", other]
    status, _, err = run(args, capsys)
    assert status == 2 and "is a sensor log, not an attitude file" in err and "--force" in err
    assert other.read_bytes() == (d / "log.csv").read_bytes()
    assert run(args + ["--force"], capsys)[0] == 0
    assert other.read_text().startswith("t,qw,")
    assert run(args, capsys)[0] == 0  # an attitude file replaced by an attitude file: no --force


def test_results_on_stdout_the_rest_on_stderr_with_one_prefix(run_dir, tmp_path, capsys):
    d = run_dir
    status, out, err = run(["estimate", d / "log.csv", "--layout", d / "layout.toml", "-o", tmp_path / "a.csv"], capsys)
    assert status == 0 and out == ""
    assert err and all(line.startswith("optosphere estimate: ") for line in err.splitlines()), err
    status, out, err = run(["calibrate", d / "log.csv", "--layout", d / "layout.toml", "-o", tmp_path / "c.toml",
                            "-q"], capsys)
    assert status == 0 and "s1" in out and "s8" in out, out  # the table is a result
    assert err == ""  # quiet, nothing to warn about
    status, out, err = run(["calibrate", d / "log.csv", "--layout", d / "layout.toml", "-o", tmp_path / "c.toml",
                            "-v"], capsys)
    assert status == 0 and "s8" in out and "calibrated" in err
    assert all(line.startswith("optosphere calibrate: ") for line in err.splitlines()), err


def test_quiet_never_hides_a_warning_that_changes_the_result(run_dir, tmp_path, capsys):
    d = run_dir
    layout = osp.Layout.octant()
    log = osp.read_log(d / "log.csv", layout)
    counts = np.array(log.counts)
    counts[:, 7] = np.nan  # s8 never reads: its misalignment cannot be determined
    osp.Log(log.t, counts, names=layout.names).write_csv(tmp_path / "no-s8.csv")
    status, out, err = run(["calibrate", tmp_path / "no-s8.csv", "--layout", d / "layout.toml",
                            "-o", tmp_path / "c.toml", "--quiet"], capsys)
    assert status == 0
    assert "optosphere calibrate: warning: not identifiable:" in err and "s8" in err, err


def _cli(*args, stdin=None):
    return subprocess.run([sys.executable, "-m", "optosphere.cli", *map(str, args)], input=stdin,
                          capture_output=True)


class _Stdin:
    def __init__(self, data: bytes):
        import io

        self.buffer = io.BytesIO(data)


def test_dash_is_stdin_and_stdout(run_dir, tmp_path, capsysbinary, monkeypatch):
    d = run_dir

    def run_b(args, stdin=None):
        if stdin is not None:
            monkeypatch.setattr(sys, "stdin", _Stdin(stdin))
        status = main([str(x) for x in args])
        out, err = capsysbinary.readouterr()
        return status, out, err

    status, _, err = run_b(["estimate", d / "log.csv", "--layout", d / "layout.toml", "-o", tmp_path / "a.csv", "-q"])
    assert status == 0, err
    status, out, err = run_b(["estimate", "-", "--layout", d / "layout.toml", "-o", "-", "-q"],
                             stdin=(d / "log.csv").read_bytes())
    assert status == 0, err
    assert out == (tmp_path / "a.csv").read_bytes() and err == b""
    # From a file in pieces to stdout: the same bytes.
    status, pieces, err = run_b(["estimate", d / "log.csv", "--layout", d / "layout.toml", "-o", "-", "-q",
                                 "--chunk-rows", 37])
    assert status == 0 and pieces == out, err
    # A calibrated layout on stdout: the table goes to stderr, stdout stays a valid layout.
    status, out, err = run_b(["calibrate", "-", "--layout", d / "layout.toml", "-o", "-"],
                             stdin=(d / "log.csv").read_bytes())
    assert status == 0, err
    (tmp_path / "c.toml").write_bytes(out)
    assert osp.Layout.from_toml(tmp_path / "c.toml").names == osp.Layout.octant().names
    assert b"s8" in err
    status, _, err = run_b(["estimate", "-", "--layout", d / "layout.toml", "-o", "-"], stdin=b"t,s1_dx\n0.1,abc\n")
    assert status == 2 and b"standard input" in err
    # And through a real pipe, once.
    piped = _cli("compare", "-", d / "truth.csv", stdin=(tmp_path / "a.csv").read_bytes())
    assert piped.returncode == 0 and b"error angle" in piped.stdout, piped.stderr


def test_version_and_help_for_every_argument():
    r = _cli("-V")
    assert r.returncode == 0 and r.stdout.decode().strip() == f"optosphere {osp.__version__}"  # the entry point
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert [name for name, _ in COMMANDS] == list(sub.choices)
    for name, p in sub.choices.items():
        dests = set()
        for action in p._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, f"optosphere {name}: {action.option_strings or action.dest} has no help text"
            dests.add(action.dest)
        assert {"quiet", "verbose"} <= dests, f"optosphere {name} lacks -q/-v"
        if "out" in dests:
            assert "-o" in next(a for a in p._actions if a.dest == "out").option_strings
            assert "force" in dests


def test_an_unwritable_output_names_the_path_the_user_gave(run_dir, tmp_path, capsys):
    d = run_dir
    (tmp_path / "afile").write_text("x")
    status, _, err = run(["estimate", d / "log.csv", "--layout", d / "layout.toml", "-o",
                          tmp_path / "afile" / "att.csv"], capsys)
    assert status == 2 and str(tmp_path / "afile" / "att.csv") in err and ".part" not in err
    # The writer itself (the API) also names the file asked for, not its temporary file.
    with pytest.raises(OSError) as exc:
        osp.Layout.octant().to_toml(tmp_path / "afile" / "l.toml")
    assert exc.value.filename == str(tmp_path / "afile" / "l.toml")


@pytest.mark.parametrize("text, words", [
    ("0.002,1,2,3,4\n0.004,1,2,3,4\n", ["line 1", "numbers, not a header", "header row"]),
    ("t;s1_dx;s1_dy\n0,002;1;2\n", ["semicolons", "decimal commas", "'0.5', not '0,5'"]),
    ("t," + ",".join(f"s{i}_d{a}" for i in range(1, 9) for a in "xy") + "\n0,002" + ",1" * 16 + "\n",
     ["line 2", "decimal commas"]),
    ("t,east_dx,east_dy,west_dx,west_dy\n0.1,1,2,3,4\n", ["east, west", "s1, s2, s3", "s8"]),
])
def test_log_messages_say_what_to_fix(tmp_path, capsys, text, words):
    (tmp_path / "log.csv").write_text(text)
    osp.Layout.octant().to_toml(tmp_path / "l.toml")
    status, _, err = run(["estimate", tmp_path / "log.csv", "--layout", tmp_path / "l.toml", "-o",
                          tmp_path / "a.csv"], capsys)
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert err.startswith("optosphere estimate: error: ")
    for w in words:
        assert w in err, err
    assert not (tmp_path / "a.csv").exists()


def test_exclusions_are_reported_with_their_times(tmp_path, capsys):
    from optosphere.simulation.faults import parse_fault

    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=4.0, seed=3, faults=(parse_fault("stuck:s2:1:1.5"),))
    sim.log.write_csv(tmp_path / "log.csv")
    layout.to_toml(tmp_path / "l.toml")
    status, _, err = run(["estimate", tmp_path / "log.csv", "--layout", tmp_path / "l.toml", "-o",
                          tmp_path / "a.csv"], capsys)
    assert status == 0
    track = osp.estimate(sim.log, layout)
    out = (track.excluded & 2) != 0
    first, last = track.t[out][0], track.t[out][-1]
    assert first >= 1.0 and f"s2 excluded at {first:.6g}-" in err and f"{last:.6g} s" in err, err


def test_a_parquet_output_is_told_by_its_columns(run_dir, tmp_path, capsys):
    from test_stream_parquet import need_pyarrow

    need_pyarrow()
    d = run_dir
    log = osp.read_log(d / "log.csv", osp.Layout.octant())
    log.write(tmp_path / "log.parquet")
    args = ["estimate", d / "log.csv", "--layout", d / "layout.toml", "-q"]
    assert run(args + ["-o", tmp_path / "att.parquet"], capsys)[0] == 0
    assert run(args + ["-o", tmp_path / "att.parquet"], capsys)[0] == 0  # attitude over attitude
    status, _, err = run(args + ["-o", tmp_path / "log.parquet"], capsys)  # a log: needs --force
    assert status == 2 and "is a sensor log" in err


def test_a_durable_write_syncs_the_file_and_then_its_folder(tmp_path, monkeypatch):
    # A recording's summary must survive a power cut: the rename alone can reach the disk
    # before the data it names.  The file's data is synced before the rename, the folder after.
    import optosphere.io._csv as csvio
    calls = []
    real_fsync, real_replace = os.fsync, os.replace
    monkeypatch.setattr(csvio.os, "fsync", lambda fd: (calls.append(("fsync", os.path.isdir(f"/proc/self/fd/{fd}"))),
                                                        real_fsync(fd)))
    monkeypatch.setattr(csvio.os, "replace", lambda a, b: (calls.append(("replace", None)), real_replace(a, b)))
    path = tmp_path / "summary.json"
    csvio.atomic_write_text(path, "{}\n", durable=True)
    assert path.read_text() == "{}\n"
    assert calls == [("fsync", False), ("replace", None), ("fsync", True)]
    calls.clear()
    csvio.atomic_write_text(path, "{}\n")  # an ordinary output: no disk round trips
    assert calls == [("replace", None)]
