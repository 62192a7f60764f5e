"""The link protocol on the Python side: the C codec against the reference, property-based tests
of the decoder (Hypothesis), the assembly of frames into log rows, and running totals at work."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import optosphere as osp
from optosphere.io import link
from optosphere.io.assembly import Assembler, LinkMismatch
from optosphere.simulation.emulator import Emulator, LinkFaults

EXAMPLE = bytes.fromhex(  # docs/link.md, worked example (also tests/c/link_example.inc)
    "04120207010103204e0102050101 07fdffffff641102010101010101010602 5e96d56d00".replace(" ", ""))


def test_c_codec_is_built():
    assert link.available(), "optosphere.io._link is not built: pip install -e ."


def test_crc_and_worked_example():
    assert link.crc32c(b"123456789") == 0xE3069283 == link.py_crc32c(b"123456789")
    f = link.py_encode_data(7, 20000, [[5, -3], [256, 0]], [100, 0],
                            [link.ST_VALID | link.ST_SQUAL, link.ST_LIFT])
    assert f == EXAMPLE
    wire, ends = link.encode_data(7, [20000], np.array([[[5, -3], [256, 0]]]), [[100, 0]], [[0x11, 0x02]])
    assert bytes(wire) == EXAMPLE and ends.tolist() == [len(EXAMPLE)]
    rec = link.Decoder(2).feed(EXAMPLE)
    assert rec.tolist() == [[2, 7, 20000, 2, 5, 2**32 - 3, 100, 0x11, 256, 0, 0, 0x02]]
    assert link.layout_id(["s1", "s2"]) == link.crc32c(b"s1\ns2\n")


def _frames(rng, n_frames, n_sensors):
    t = np.cumsum(rng.integers(1, 1000, n_frames))
    tot = rng.integers(-(2**40), 2**40, (n_frames, n_sensors, 2))
    q = rng.integers(0, 256, (n_frames, n_sensors))
    s = rng.integers(0, 32, (n_frames, n_sensors))
    return t, tot, q, s


def test_c_and_python_codecs_agree_on_random_frames_and_garbage():
    rng = np.random.default_rng(1)
    for n in (1, 3, 8, 32):
        t, tot, q, s = _frames(rng, 50, n)
        wire, ends = link.encode_data(123, t, tot, q, s)
        ref = b"".join(link.py_encode_data(123 + k, int(t[k]), tot[k], q[k], s[k]) for k in range(50))
        assert bytes(wire) == ref
        hdr = link.encode_header(n, 8_000_000, 77, 99, 123)
        assert hdr == link.py_encode_header(n, 8_000_000, 77, 99, 123)
        junk = rng.integers(0, 256, 3000, dtype=np.uint8).tobytes()
        stream = junk + b"\x00" + hdr + bytes(wire) + junk[:500] + bytes(wire[: ends[3]]) + link.encode_header(n, 1, 2, 3, 4, version=2)
        a, b = link.Decoder(n), link.PyDecoder(n)
        ra, rb = a.feed(stream), b.feed(stream)
        assert np.array_equal(ra, rb)
        sa, sb = a.stats, b.stats
        assert sa == sb
        data = ra[ra[:, 0] == link.REC_DATA]
        assert len(data) >= 50 and ra[-1, :2].tolist() == [link.REC_VERSION, 2]
        # Every frame as sent (the first 50 data rows after the header).
        k0 = int(np.flatnonzero(ra[:, 0] == link.REC_HEADER)[0])
        body = ra[k0 + 1 : k0 + 51]
        assert body[:, 1].tolist() == list(range(123, 173))
        assert np.array_equal(body[:, 4::4][:, :n], tot[:, :, 0] & 0xFFFFFFFF)


@st.composite
def streams(draw):
    """Valid frames of random content with mutations: flips, insertions, deletions, cuts."""
    n = draw(st.integers(1, 8))
    k = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    t, tot, q, s = _frames(rng, k, n)
    wire = bytearray(link.encode_data(0, t, tot, q, s)[0].tobytes())
    for op in draw(st.lists(st.tuples(st.integers(0, 3), st.integers(0, 10_000), st.binary(min_size=1, max_size=20)),
                            max_size=6)):
        kind, at, junk = op
        at = at % (len(wire) + 1)
        if kind == 0 and at < len(wire):
            wire[at] ^= junk[0] or 1
        elif kind == 1:
            wire[at:at] = junk
        elif kind == 2:
            del wire[at : at + len(junk)]
        else:
            wire = wire[:at] + wire[at + len(junk) :]
    return n, (t, tot, q, s), bytes(wire), draw(st.lists(st.integers(1, 50), max_size=5))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(streams())
def test_decoder_property_no_crash_and_nothing_accepted_that_was_not_sent(case):
    n, (t, tot, q, s), wire, cuts = case
    c = link.Decoder(n)
    # Fed in arbitrary pieces: the same rows as all at once, and as the reference.
    pieces, pos = [], 0
    for k in cuts:
        pieces.append(wire[pos : pos + k])
        pos += k
    pieces.append(wire[pos:])
    rows = np.concatenate([c.feed(p) for p in pieces])
    ref = link.PyDecoder(n).feed(wire)
    assert np.array_equal(rows, ref)
    sent = {(k, int(t[k] & 0xFFFFFFFF)): k for k in range(len(t))}
    for r in rows:
        assert r[0] == link.REC_DATA  # no header was sent; random bytes never make one
        k = sent.get((int(r[1]), int(r[2])))
        assert k is not None
        assert r[3] == n
        got = r[4 : 4 + 4 * n].reshape(n, 4)
        assert np.array_equal(got[:, :2], tot[k] & 0xFFFFFFFF)
        assert np.array_equal(got[:, 2], q[k]) and np.array_equal(got[:, 3], s[k])


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=3000))
def test_decoder_property_random_bytes(data):
    c, p = link.Decoder(4), link.PyDecoder(4)
    a, b = c.feed(data), p.feed(data)
    assert np.array_equal(a, b)
    assert c.stats == p.stats
    assert c.stats["bytes"] == len(data)


# ---------------------------------------------------------------------- assembly


def _emulator(n=400, faults=None, motion="smooth", seed=3, dt=0.002):
    layout = osp.Layout.octant()
    sim = osp.simulate(layout, duration_s=n * dt, dt_s=dt, seed=seed, rounding=True, motion_kind=motion, rate_dps=20)
    return sim, Emulator(sim.log, sim.layout, faults, boot_id=0xABCD)


def _assemble(emu, wire, layout):
    dec = link.Decoder(layout.n_sensors)
    asm = Assembler(layout.n_sensors, link.layout_id(layout.names), "octant")
    asm.connect()
    return asm, asm.feed(dec.feed(wire))


def test_assembly_gives_the_instrument_log_and_totals_survive_lost_frames():
    sim, emu = _emulator(faults=LinkFaults(drop=0.1, seed=5))
    wire = emu.header(0) + emu.frames(0, len(emu))
    asm, rows = _assemble(emu, wire, sim.layout)
    e = emu.instrument_log
    dropped = {s for s, k in emu.fault_log if k == "drop"}
    assert asm.c.lost == len(dropped) > 10 and asm.c.rows == len(e) - len(dropped)
    idx = np.searchsorted(e.t, rows.t)
    assert np.array_equal(e.t[idx], rows.t)
    assert sorted(set(range(len(e))) - set(idx.tolist())) == sorted(dropped)
    # The row after a loss holds the lost frames' counts: cumulative counts agree exactly.
    assert np.array_equal(np.nancumsum(e.counts, 0)[idx], np.nancumsum(rows.counts, 0))
    contiguous = np.concatenate([[idx[0] == 0], np.diff(idx) == 1])
    assert np.array_equal(e.counts[idx[contiguous]], rows.counts[contiguous])
    assert sum(g.lost for g in asm.take_gaps()) == len(dropped)


def test_assembly_rules_join_late_duplicates_wrap_reset():
    layout = osp.Layout.octant()
    n = 8
    asm = Assembler(n, link.layout_id(layout.names))
    dec = link.Decoder(n)
    t = np.array([2**32 - 300, 2**32 - 100, 100, 300, 500])  # the us clock wraps
    tot = np.zeros((5, n, 2), np.int64)
    tot[:, 0, 0] = [2**32 - 2, 2**32 - 1, 1, 2, 5]  # the totals wrap too
    q = np.full((5, n), 50)
    s = np.full((5, n), link.ST_VALID | link.ST_SQUAL)
    s[3, 1] = link.ST_LIFT
    wire, ends = link.encode_data(1000, t, tot, q, s)
    w = bytes(wire)
    hdr = link.encode_header(n, 50_000, link.layout_id(layout.names), 7, 1000)
    asm.connect()
    rows = asm.feed(dec.feed(w[: ends[0]] + hdr + w[ends[0] :] + w[ends[1] : ends[2]]))  # frame 1002 twice
    assert asm.c.joined_at_seq == 1000 and asm.c.duplicates == 1 and asm.c.lost == 0
    assert rows.counts[:, 0, 0].tolist() == [1, 2, 1, 3]
    assert np.isnan(rows.counts[2, 1]).all() and np.isnan(rows.squal[2, 1])
    assert np.all(np.diff(rows.t) > 0) and rows.t[1] - rows.t[0] == pytest.approx(200e-6, abs=1e-12)
    # A reset: new boot id, seq and totals from zero; t carries on after the host-measured gap.
    asm.connect(host_gap_s=2.0)
    tot2 = np.zeros((2, n, 2), np.int64)
    tot2[:, 0, 0] = [4, 6]
    w2, _ = link.encode_data(0, [1000, 2000], tot2, q[:2], s[:2])
    rows2 = asm.feed(dec.feed(link.encode_header(n, 50_000, 0, 8, 0) + bytes(w2)))
    assert asm.c.resets == 1 and asm.c.reconnects == 1
    assert rows2.counts[:, 0, 0].tolist() == [4, 2]
    assert rows2.t[0] == pytest.approx(rows.t[-1] + 2.0 + 1000e-6, abs=1e-9)
    assert [g.kind for g in asm.take_gaps()][-1] == "reset"


def test_header_not_matching_the_layout_or_version_is_refused():
    layout = osp.Layout.octant()
    dec = link.Decoder(8)
    for hdr, what in ((link.encode_header(4, 1000, 0, 1, 0), "reports 4 sensors"),
                      (link.encode_header(8, 1000, 12345, 1, 0), "layout identifier"),
                      (link.encode_header(8, 1000, 0, 1, 0, version=3), "version 3")):
        asm = Assembler(8, link.layout_id(layout.names), "L.toml")
        asm.connect()
        with pytest.raises(LinkMismatch, match=what):
            asm.feed(dec.feed(hdr))


def _final_error_deg(sim, rows):
    tr = osp.estimate(osp.Log(rows.t, rows.counts), sim.layout, monitor=False)
    q_true = sim.quat[np.searchsorted(sim.t, rows.t[-1] - 1e-9)]
    q_est = tr.quat[-1]
    return np.degrees(2 * np.arccos(min(1.0, abs(float(np.dot(q_true, q_est))))))


def test_five_percent_dropped_costs_no_attitude_accuracy():
    """Running totals: the final attitude error with 5 % of frames lost is within 1.1x of the
    error with none lost (the lost frames' rotation is in the next frame's difference)."""
    ratios = []
    for seed in (1, 2, 3):
        sim, emu = _emulator(n=5000, seed=seed)
        _, full = _assemble(emu, emu.header(0) + emu.frames(0, len(emu)), sim.layout)
        _, emu_d = _emulator(n=5000, seed=seed, faults=LinkFaults(drop=0.05, seed=seed))
        asm, lossy = _assemble(emu_d, emu_d.header(0) + emu_d.frames(0, len(emu_d)), sim.layout)
        assert 0.04 * 5000 < asm.c.lost < 0.06 * 5000
        if lossy.t[-1] != full.t[-1]:  # the last frame dropped: compare at the same time
            full_rows = full
            k = np.searchsorted(full.t, lossy.t[-1])
            full = type(full)(full_rows.t[: k + 1], full_rows.counts[: k + 1], full_rows.squal[: k + 1])
        e0, e1 = _final_error_deg(sim, full), _final_error_deg(sim, lossy)
        assert e0 > 0
        ratios.append(e1 / e0)
    assert max(ratios) <= 1.1, ratios
