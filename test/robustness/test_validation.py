"""The input screen (rocket_ads.estimation.validation): each documented rule, both paths alike."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rocket_ads.estimation.streaming import Rejections, StreamingFilter
from rocket_ads.estimation.validation import (
    InputError,
    InputScreen,
    ValidationConfig,
    field_magnitude_bad,
    iso_stamp,
    screen_arrays,
)

T0 = 1_121_000_000_000_000_000  # 2005-07-10T12:53:20Z
DT = 5_000_000  # 200 Hz


def make(**kw: float) -> tuple[InputScreen, Rejections, list[str]]:
    msgs: list[str] = []
    rej = Rejections(msgs.append, names={"gyro": "imu/data_raw", "mag": "imu/mag"})
    return InputScreen(ValidationConfig(**kw), rej, msgs.append, rej.names), rej, msgs


def accepted(screen: InputScreen, topic: str, samples: list[tuple[int, object]]) -> list[int]:
    out = []
    for t, v in samples:
        out += [r[1] for r in screen.push(topic, t, v) if r[0] == topic]
    out += [r[1] for r in screen.finish() if r[0] == topic]
    return out


def test_iso_stamp() -> None:
    assert iso_stamp(T0 + 5) == "2005-07-10T12:53:20.000000005Z"


def test_value_rules() -> None:
    s, rej, msgs = make()
    w = np.array([1.0, 0.0, 0.0])
    assert accepted(s, "gyro", [(T0, w), (T0 + DT, [np.nan, 0, 0]), (T0 + 2 * DT, [0, 70.0, 0])])
    assert rej.counts["gyro"] == {"non_finite": 1, "saturated": 1}
    assert "imu/data_raw" in msgs[0] and "2005-07-10T12:53:20.005000000Z" in msgs[0]
    assert str(T0 + DT) in msgs[0]
    assert accepted(s, "sun", [(T0, [1024.0]), (T0 + DT, [-1024.5]), (T0 + 2 * DT, [np.inf])]) == [
        T0
    ]
    assert rej.counts["sun"] == {"off_array": 1, "non_finite": 1}
    got = accepted(s, "gps", [(T0, [69.0, 16.0, 1e5]), (T0 + DT, [91.0, 16.0, 1e5]),
                              (T0 + 2 * DT, [69.0, 16.0, -2e4])])  # fmt: skip
    assert got == [T0] and rej.counts["gps"] == {"out_of_range": 2}
    # 0 switches a check off
    s2, rej2, _ = make(gyro_range=0.0, sun_max_px=0.0)
    assert accepted(s2, "gyro", [(T0, [500.0, 0, 0])]) == [T0]
    assert accepted(s2, "sun", [(T0, [5000.0])]) == [T0] and rej2.total() == 0


def test_stamp_rules() -> None:
    s, rej, _ = make()
    w = np.zeros(3)
    seq = [T0, T0 + DT, T0 + DT, T0 + 2 * DT, T0 + DT + DT // 2, T0 + 3 * DT, T0 + 4 * DT]
    assert accepted(s, "gyro", [(t, w) for t in seq]) == [T0 + k * DT for k in range(5)]
    assert rej.counts["gyro"] == {"duplicate": 1, "out_of_order": 1}


def gyro_stream(n: int) -> list[tuple[int, np.ndarray]]:
    return [(T0 + k * DT, np.array([30.0, 0.1 * k, 0.0])) for k in range(n)]


def test_small_forward_stamp_error_is_rejected_not_the_readings_after_it() -> None:
    """A flipped bit 28 of header.stamp.nanosec puts one reading 0.27 s ahead, below
    max_gap_s: the reading is rejected (the next one lies between it and the previous), not
    the 53 good readings up to its stamp; with stamp_hold 0 (the screen before it) those were
    rejected as out of order and the wrong stamp accepted."""
    err = 2**28  # ns
    seq = gyro_stream(100)
    seq[40] = (seq[40][0] + err, seq[40][1])
    s, rej, msgs = make()
    assert accepted(s, "gyro", seq) == [t for k, (t, _) in enumerate(seq) if k != 40]
    assert rej.counts["gyro"] == {"stamp_jump": 1}
    assert any("stamp_jump" in m and str(seq[40][0]) in m and "0.273435 s after" in m for m in msgs)
    s, rej, _ = make(stamp_hold=0.0)
    got = accepted(s, "gyro", seq)
    assert seq[40][0] in got and rej.counts["gyro"] == {"out_of_order": err // DT}
    # the magnetometer (100 Hz, between the gyro's readings): the next TAM reading arrives
    # before the gyro reaches the wrong stamp, and rejects it
    s, rej, _ = make()
    b = np.array([2e4, 0.0, 4e4])
    mags = [T0 + 2 * k * DT + 7 for k in range(50)]
    mags[20] += err
    kept = []
    for k, (t, w) in enumerate(seq):
        rel = s.push("gyro", t, w) + (s.push("mag", mags[k // 2], b) if k % 2 == 0 else [])
        kept += [r[1] for r in rel if r[0] == "mag"]  # (a held one is released by the gyro)
    kept += [r[1] for r in s.finish() if r[0] == "mag"]
    assert kept == [t for k, t in enumerate(mags) if k != 20]
    assert rej.counts["mag"] == {"stamp_jump": 1}


def test_the_second_and_the_last_reading() -> None:
    """The topic's second reading waits for the third (no interval known yet); a last
    reading after lost ones is accepted at the end (nothing contradicts it)."""
    seq = gyro_stream(100)
    seq[1] = (seq[1][0] + 2**28, seq[1][1])
    s, rej, _ = make()
    assert accepted(s, "gyro", seq) == [t for k, (t, _) in enumerate(seq) if k != 1]
    assert rej.counts["gyro"] == {"stamp_jump": 1}
    seq = gyro_stream(100)
    del seq[98]
    s, rej, _ = make()
    assert accepted(s, "gyro", seq) == [t for t, _ in seq] and rej.total() == 0
    s, rej, _ = make()
    assert accepted(s, "gyro", seq[:2]) == [t for t, _ in seq[:2]] and rej.total() == 0


def test_held_steps_lost_readings_and_ambiguous_order() -> None:
    s, rej, _ = make()
    seq = gyro_stream(30)
    del seq[12:22]  # ten lost readings: held, then confirmed by the next one
    assert accepted(s, "gyro", seq) == [t for t, _ in seq] and rej.total() == 0
    # a reading after the hole with a wrong earlier stamp below the previous accepted one, or
    # repeating the held one, says nothing about the held one: it waits for the next reading
    for bad, reason in ((T0 + 11 * DT - DT // 2, "out_of_order"), (T0 + 22 * DT, "duplicate")):
        s, rej, _ = make()
        seq2 = seq[:13] + [(bad, seq[13][1])] + seq[13:]
        assert accepted(s, "gyro", seq2) == [t for t, _ in seq] and rej.counts["gyro"] == {
            reason: 1
        }
    # which of two readings is wrong when the second lies between the previous one and the
    # first: the first (ahead of the topic's cadence), and the readings go on from the second
    s, rej, _ = make()
    seq3 = [T0, T0 + DT, T0 + 3 * DT, T0 + 2 * DT, T0 + 4 * DT, T0 + 5 * DT]
    assert accepted(s, "gyro", [(t, np.zeros(3)) for t in seq3]) == [
        T0, T0 + DT, T0 + 2 * DT, T0 + 4 * DT, T0 + 5 * DT
    ]  # fmt: skip
    assert rej.counts["gyro"] == {"stamp_jump": 1}


def test_isolated_forward_jump_is_rejected_not_fatal() -> None:
    s, rej, msgs = make()
    w = np.zeros(3)
    jump = T0 + 2 * DT + 2048 * 1_000_000_000  # a flipped bit in header.stamp.sec
    seq = [T0, T0 + DT, jump, T0 + 3 * DT, T0 + 4 * DT]
    assert accepted(s, "gyro", [(t, w) for t in seq]) == [T0, T0 + DT, T0 + 3 * DT, T0 + 4 * DT]
    assert rej.counts["gyro"] == {"stamp_jump": 1}
    assert any("stamp_jump" in m and str(jump) in m for m in msgs)
    # a jump on the last sample is never confirmed
    s, rej, _ = make()
    assert accepted(s, "gyro", [(T0, w), (T0 + DT, w), (T0 + DT + 5 * 10**9, w)]) == [T0, T0 + DT]
    assert rej.counts["gyro"] == {"stamp_jump": 1}


def test_the_first_reading_is_checked_by_the_next() -> None:
    """A topic's first reading is held for its next one: a wrong stamp ahead there (every
    reading up to it would be out of order) costs that reading alone; so does a gyro's first
    reading far behind (a gap beyond max_gap_s that stopped the run: a false start)."""
    seq = gyro_stream(100)
    good = [t for t, _ in seq[1:]]
    nxt = f"stamp_jump (not confirmed: the next sample is at stamp {seq[1][0]} ns"
    far = "false_start (1 reading(s) over 0 s, then a gap of"
    for wrong, why in ((T0 + 2**28, nxt), (T0 + 10**12, nxt), (0, f"{far} 1.121e+09 s"),
                       (T0 - 2 * 10**9, f"{far} 2.005 s")):  # fmt: skip
        s, rej, msgs = make()
        assert accepted(s, "gyro", [(wrong, seq[0][1])] + seq[1:]) == good, wrong
        assert rej.total() == 1
        (m,) = [m for m in msgs if "rejected" in m]
        assert f"stamp {wrong} ns" in m and why in m, m
    # the screen without stamp_hold: the 53 readings up to a stamp 0.27 s ahead are lost
    s, rej, _ = make(stamp_hold=0.0)
    assert len(accepted(s, "gyro", [(T0 + 2**28, seq[0][1])] + seq[1:])) == 100 - 53
    # the gyro's own second reading within max_gap_s confirms the first; a TAM reading's is
    # not limited by max_gap_s (a slow topic), only contradicted by a next one before it
    s, rej, _ = make()
    assert accepted(s, "gyro", [(T0 - 9 * 10**8, seq[0][1])] + seq[1:]) == [T0 - 9 * 10**8] + good
    b = np.array([2e4, 0.0, 4e4])
    mags = [T0 + k * 10**8 for k in range(20)]
    s, rej, _ = make()
    early = [T0 - 5 * 10**9] + mags[1:]
    assert accepted(s, "mag", [(t, b) for t in early]) == early and rej.total() == 0
    s, rej, _ = make()
    assert accepted(s, "mag", [(t, b) for t in [T0 + 2**28] + mags[1:]]) == mags[1:]
    assert rej.counts["mag"] == {"stamp_jump": 1}
    # a first fix stamped 0 (more than a day before the next: the IGRF epoch became 1970)
    s, rej, msgs = make()
    fix = np.array([69.3, 16.0, 1e3])
    assert accepted(s, "gps", [(t, fix) for t in [0] + mags[1:]]) == mags[1:]
    assert rej.counts["gps"] == {"stamp_jump": 1}
    assert any("next sample is 1.121e+09 s later (over a day)" in m for m in msgs)


def test_gaps_flagged_and_fatal() -> None:
    s, rej, msgs = make(gap_s=0.1, max_gap_s=1.0)
    w = np.zeros(3)
    seq = [T0, T0 + DT, T0 + DT + 500_000_000, T0 + 2 * DT + 500_000_000]
    assert len(accepted(s, "gyro", [(t, w) for t in seq])) == 4
    assert s.gaps["count"] == 1 and s.gaps["max_s"] == pytest.approx(0.5)
    assert rej.total() == 0 and any("gap of 0.5 s" in m for m in msgs)
    # a gap beyond max_gap_s after at least max_gap_s of readings stops the run
    s, _, _ = make(max_gap_s=1.0)
    for k in range(201):
        s.push("gyro", T0 + k * DT, w)
    t_after = T0 + 200 * DT + 3_000_000_000
    assert [r[1] for r in s.push("gyro", t_after, w)] == []
    assert s.last_status == "held"  # held: not yet confirmed
    with pytest.raises(InputError) as exc:
        s.push("gyro", t_after + DT, w)  # confirmed: a real 3 s gap
    text = str(exc.value)
    assert "imu/data_raw" in text and "gap of 3 s" in text and str(t_after) in text
    assert iso_stamp(t_after) in text and "max_gap_s" in text


def test_a_false_start_is_dropped_not_fatal() -> None:
    """The gyro's first readings, spanning less than max_gap_s, then a gap beyond it: the
    clock of a recorder set after they were stamped (or wrong first stamps).  Those readings
    are dropped with a warning and the flight starts after the gap; until the start spans
    max_gap_s its readings are kept back (the streaming filter's horizon stays below them)."""
    s, rej, msgs = make(max_gap_s=1.0)
    w = np.zeros(3)
    boot = [10**9 + k * DT for k in range(5)]  # 1 s after the epoch
    seq = gyro_stream(400)
    got = []
    for t, v in [(t, w) for t in boot] + seq[:200]:
        got += [r[1] for r in s.push("gyro", t, v)]
        # kept back, both segments (the one before the gap until the one after it is sure)
        assert s.held("gyro") == boot[0]
    assert got == [] and rej.total() == 0
    got += [r[1] for r in s.push("gyro", *seq[200])]  # the start spans max_gap_s: released
    assert got == [t for t, _ in seq[:201]] and s.held("gyro") is None
    assert accepted(s, "gyro", seq[201:]) == [t for t, _ in seq[201:]]
    assert rej.counts["gyro"] == {"false_start": 5} and s.gaps["count"] == 0
    (m,) = [m for m in msgs if "false_start" in m and m.startswith("rejected")]
    assert f"stamp {boot[0]} ns" in m and "5 reading(s) over 0.02 s, then a gap of 1.121e+09 s" in m
    # the wrong stamps after the gap (two readings 1000 s ahead within the first second):
    # the next reading lies between the two segments, so the start goes on; a gap within a
    # dropped segment is not the flight's
    s, rej, _ = make(max_gap_s=1.0, gap_s=0.1)
    bad = [(t + 10**12, v) if k in (3, 4) else (t, v) for k, (t, v) in enumerate(seq)]
    assert accepted(s, "gyro", bad) == [t for k, (t, _) in enumerate(seq) if k not in (3, 4)]
    assert rej.counts["gyro"] == {"stamp_jump": 2} and s.gaps["count"] == 0
    s, rej, _ = make(max_gap_s=1.0, gap_s=0.1)
    early = [10**9, 10**9 + DT, 10**9 + 40 * DT]  # (a 0.19 s gap among them)
    assert accepted(s, "gyro", [(t, w) for t in early] + seq) == [t for t, _ in seq]
    assert rej.counts["gyro"] == {"false_start": 3} and s.gaps["count"] == 0
    # a flight shorter than max_gap_s: its readings are released at the end
    s, rej, _ = make(max_gap_s=1.0)
    assert accepted(s, "gyro", seq[:50]) == [t for t, _ in seq[:50]] and rej.total() == 0


def test_spike_and_reset() -> None:
    s, rej, msgs = make(gyro_spike=10.0, spike_reset=3)
    base = np.array([30.0, 0.5, -0.5])
    seq = [(T0, base), (T0 + DT, base + [25.0, 0, 0]), (T0 + 2 * DT, base + [0.1, 0, 0])]
    assert accepted(s, "gyro", seq) == [T0, T0 + 2 * DT]
    assert rej.counts["gyro"] == {"spike": 1}
    # a real step: after three consecutive "spikes" the new level is accepted
    s, rej, msgs = make(gyro_spike=10.0, spike_reset=3)
    seq = [(T0 + k * DT, base if k < 2 else base + [20.0, 0, 0]) for k in range(6)]
    got = accepted(s, "gyro", seq)
    assert got == [T0, T0 + DT, T0 + 4 * DT, T0 + 5 * DT] and rej.counts["gyro"] == {"spike": 2}
    assert any("accepting the new rate level" in m for m in msgs)


def test_a_change_across_lost_readings_is_no_spike() -> None:
    """Ten readings lost (a telemetry frame): the rate had their time to change, so the
    change allowed grows with the interval in nominal ones (RICH's 1000 deg/s roll
    oscillation moves 16-21 rad/s over 55 ms: those readings were rejected as spikes, the
    hole grew and the flight was lost); the same change over one interval is a spike, and a
    rejected reading does not widen the allowance for the next one."""
    base = np.array([30.0, 0.5, -0.5])
    s, rej, _ = make(gyro_spike=10.0, spike_reset=3)
    seq = [(T0 + k * DT, base) for k in range(12)]
    seq.append((T0 + 22 * DT, base + [19.0, 0, 0]))  # after 10 lost readings
    seq.append((T0 + 23 * DT, base + [19.5, 0, 0]))
    assert accepted(s, "gyro", seq) == [t for t, _ in seq] and rej.total() == 0
    s, rej, _ = make(gyro_spike=10.0, spike_reset=3)
    seq = [(T0 + k * DT, base) for k in range(12)] + [(T0 + 12 * DT, base + [19.0, 0, 0])]
    assert accepted(s, "gyro", seq) == [t for t, _ in seq[:-1]]
    assert rej.counts["gyro"] == {"spike": 1}
    seq2 = [(T0 + 13 * DT, base + [19.0, 0, 0])]  # the next, one interval on: still a spike
    assert accepted(s, "gyro", seq2) == [] and rej.counts["gyro"] == {"spike": 2}


def test_other_topics_confirmed_by_their_next_reading_or_the_horizon() -> None:
    """A held TAM / sun reading is decided by its own topic's next reading, never by the
    gyro passing its stamp (on the topic path the gyro's messages run ahead of the others'
    by tens of readings: a wrong future stamp behind the gyro was accepted, and the next 5
    TAM readings rejected as out of order); the streaming filter's horizon confirms what no
    reading of its topic contradicted (release_until), and the end what the gyro reached."""
    s, rej, _ = make(max_gap_s=1.0)
    w = np.zeros(3)
    b = np.array([2e4, 0.0, 4e4])
    for k in range(801):  # gyro to T0 + 4 s
        s.push("gyro", T0 + k * DT, w)
    assert s.push("sun", T0, [10.0]) == [] and s.last_status == "held"  # the first reading
    # its next one confirms it, and is held itself (no interval of the topic known yet)
    assert [r[1] for r in s.push("sun", T0 + 2 * 10**9, [12.0])] == [T0]
    assert s.last_status == "held"
    assert [r[0] for r in s.push("gyro", T0 + 801 * DT, w)] == ["gyro"]  # not the sun's
    assert s.release_until(T0 + 2 * 10**9 - 1) == []
    assert [(r[0], r[1]) for r in s.release_until(T0 + 2 * 10**9)] == [("sun", T0 + 2 * 10**9)]
    # a TAM reading 0.3 s ahead, behind the gyro's stamps: rejected by the next TAM reading
    mags = [T0 + k * 2 * DT for k in range(20)]
    mags[10] += 300_000_000
    kept = [r[1] for t in mags for r in s.push("mag", t, b) if r[0] == "mag"]
    kept += [r[1] for r in s.finish() if r[0] == "mag"]
    assert kept == [t for k, t in enumerate(mags) if k != 10]
    assert rej.counts == {"mag": {"stamp_jump": 1}}
    # at the end: a held reading the gyro reached is confirmed, one beyond it rejected
    for t_sun, ok in ((T0 + 3 * 10**9, True), (T0 + 9 * 10**9, False)):
        s2, rej2, _ = make(max_gap_s=1.0)
        for k in range(801):
            s2.push("gyro", T0 + k * DT, w)
        s2.push("sun", T0, [10.0])
        assert [r[1] for r in s2.push("sun", t_sun, [12.0])] == [T0]
        assert [r[1] for r in s2.finish()] == ([t_sun] if ok else [])
        assert rej2.total() == (0 if ok else 1)


def test_streaming_filter_keeps_a_held_gyro_reading_from_becoming_late() -> None:
    """The reading after a lost one waits for its successor; a horizon the caller declares
    final past it (it had arrived) must not make it late."""
    from rocket_ads.estimation import mekf

    sf = StreamingFilter(mekf.FilterConfig(), validation=ValidationConfig())
    seq = gyro_stream(400)  # (past the start's max_gap_s, kept back as a whole)
    del seq[250]
    for t, w in seq:
        assert sf.add_gyro(t, w)
        if t == T0 + 251 * DT:  # held: its successor has not arrived
            assert sf.screen is not None and sf.screen.held("gyro") == t
            assert sf.add_mag(t + 1_000_000, [2e4, 0.0, 4e4], [2e4, 0.0, 4e4])
            sf.advance(t + 500_000)
    sf.finish()
    assert sf.accepted["gyro"] == len(seq) and sf.rejections.total() == 0


def test_streaming_filter_confirms_a_held_reading_before_it_would_be_late() -> None:
    from rocket_ads.estimation import mekf

    sf = StreamingFilter(mekf.FilterConfig(), validation=ValidationConfig())
    for k in range(801):  # the gyro to T0 + 4 s
        assert sf.add_gyro(T0 + k * DT, [1.0, 0.0, 0.0])
    s_eci = np.array([1.0, 0.0, 0.0])
    assert sf.add_sun(T0 + DT, 10.0, s_eci, True)
    sf.advance(T0 + 10**9)
    assert sf.add_sun(T0 + 2 * 10**9, 12.0, s_eci, True)  # 2 s on, logged late: held
    assert sf.screen is not None and sf.screen.last_status == "held"
    sf.advance(T0 + 3 * 10**9)  # the horizon passes it: confirmed, not "late"
    assert sf.accepted["sun"] == 2 and sf.rejections.total() == 0


def test_field_magnitude_oracle() -> None:
    ref = np.array([[3e4, 0.0, 4e4], [0.0, 5e4, 0.0]])  # |B| = 50000 nT
    b = np.array([[3e4, 0.0, 4e4 + 5999.0], [0.0, 0.0, 56500.0]])
    assert field_magnitude_bad(b, ref, 6000.0).tolist() == [False, True]
    assert field_magnitude_bad(b, ref, 0.0).tolist() == [False, False]
    assert field_magnitude_bad(b[None], ref[None], 100.0).shape == (1, 2)


def test_config_rejects_nonsense() -> None:
    with pytest.raises(ValueError, match="max_gap_s"):
        ValidationConfig(max_gap_s=0.0)
    with pytest.raises(ValueError, match="gyro_range"):
        ValidationConfig(gyro_range=-1.0)
    c = ValidationConfig.from_params({"gyro_range": 1, "s_tam": 3.0, "spike_reset": 2.0})
    assert c.gyro_range == 1.0 and c.spike_reset == 2


# ------------------------------------------------------------------ property-based
_sample = st.tuples(
    st.sampled_from(["gyro", "gyro", "gyro", "mag", "mag", "sun", "gps"]),
    st.integers(-3, 400),  # stamp in steps (jumps, repeats, backwards)
    st.sampled_from(["ok", "nan", "inf", "big", "huge_t"]),
)


def _value(topic: str, kind: str, k: int) -> np.ndarray:
    v = {"gyro": np.array([30.0, 0.1, -0.1]), "mag": np.array([2e4, 1e4, 4e4]),
         "sun": np.array([10.0]), "gps": np.array([69.0, 16.0, 1e5])}[topic].copy()  # fmt: skip
    if kind == "nan":
        v[0] = math.nan
    elif kind == "inf":
        v[-1] = -math.inf
    elif kind == "big":
        v[0] *= 1e3
    return v


@settings(max_examples=60, deadline=None)
@given(st.lists(_sample, min_size=1, max_size=120))
def test_screen_never_crashes_and_keeps_order(samples: list) -> None:
    s, rej, _ = make(max_gap_s=1.0)
    out: dict[str, list[int]] = {}
    pushed = []
    try:
        for topic, k, kind in samples:
            t = T0 + k * DT + (2**40 if kind == "huge_t" else 0)
            pushed.append((topic, t))
            for r in s.push(topic, t, _value(topic, kind, k)):
                out.setdefault(r[0], []).append(r[1])
        for r in s.finish():
            out.setdefault(r[0], []).append(r[1])
    except InputError as exc:
        assert "gap of" in str(exc)
        return
    for topic, ts in out.items():
        assert all(b > a for a, b in zip(ts, ts[1:])), topic  # strictly increasing
        for j, t in enumerate(ts[1:], start=1):
            if t - ts[j - 1] <= 10**9:
                continue
            # a forward jump above max_gap_s is accepted only when confirmed: a later sample of
            # the topic after it, or (mag, sun, gps) a gyro sample reaching it
            later = [u for tp, u in pushed[pushed.index((topic, t)) + 1 :] if tp == topic]
            gyro = [u for tp, u in pushed if tp == "gyro"]
            assert any(u > t for u in later) or (topic != "gyro" and any(u >= t for u in gyro))
    n_acc = sum(len(v) for v in out.values())
    assert n_acc + rej.total() == len(pushed)  # every sample accepted or counted


@settings(max_examples=25, deadline=None)
@given(st.lists(_sample, min_size=1, max_size=80))
def test_array_prepass_equals_streaming_screen(samples: list) -> None:
    per: dict[str, list[tuple[int, np.ndarray]]] = {}
    for topic, k, kind in samples:
        t = T0 + k * DT + (2**40 if kind == "huge_t" else 0)
        per.setdefault(topic, []).append((t, _value(topic, kind, k)))
    arrays = {k: (np.array([t for t, _ in v], dtype=np.int64), np.array([x for _, x in v]))
              for k, v in per.items()}  # fmt: skip
    # arrival order = the order of `samples`; log time = position in the sequence
    log: dict[str, list[int]] = {}
    for j, (topic, _, _) in enumerate(samples):
        log.setdefault(topic, []).append(j)
    s1, r1, _ = make()
    s2, r2, _ = make()
    s3, r3, _ = make()
    try:
        kept = screen_arrays(s1, arrays, {k: np.array(v) for k, v in log.items()})
    except InputError:
        kept = None
    try:  # the per-sample loop, never the bulk path
        slow = screen_arrays(s3, arrays, {k: np.array(v) for k, v in log.items()}, fast=False)
    except InputError:
        slow = None
    assert (kept is None) == (slow is None)
    if kept is not None and slow is not None:
        assert r1.counts == r3.counts and s1.received == s3.received and s1.gaps == s3.gaps
        assert {k: v.tolist() for k, v in kept.items()} == {k: v.tolist() for k, v in slow.items()}
    stream: dict[str, list[int]] = {}
    idx = {k: 0 for k in per}
    try:
        for topic, _, _ in samples:
            i = idx[topic]
            idx[topic] += 1
            t, v = per[topic][i]
            for r in s2.push(topic, t, v, i):
                stream.setdefault(r[0], []).append(r[3])
        for r in s2.finish():
            stream.setdefault(r[0], []).append(r[3])
    except InputError:
        assert kept is None
        return
    assert kept is not None and r1.counts == r2.counts
    for k in per:
        assert kept[k].tolist() == sorted(stream.get(k, [])), k


def _screen_state(s: InputScreen) -> dict[str, object]:
    return {
        k: (st.last_t, None if st.last_v is None else np.asarray(st.last_v).tolist(),
            st.cand, st.n_spike, list(st.recent_d), st.started, len(st.start))
        for k, st in s._st.items()
    }  # fmt: skip


def test_clean_bag_takes_the_bulk_path_with_the_loops_end_state(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """A clean flight is screened in bulk; result and end state equal the per-sample loop's."""
    rng = np.random.default_rng(5)
    n = 2000
    tg = T0 + np.arange(n, dtype=np.int64) * DT
    arrays = {
        "gyro": (tg, rng.normal(0.0, 0.5, (n, 3))),
        "mag": (tg[::2] + 7, rng.normal(0.0, 3e4, (n // 2, 3))),
        "sun": (tg[::50] + 3, rng.uniform(-900.0, 900.0, (n // 50, 1))),
        "gps": (tg[::20], np.column_stack([np.full(n // 20, 69.3), np.full(n // 20, 16.0),
                                           np.linspace(0.0, 1e5, n // 20)])),
    }  # fmt: skip
    log = {"gyro": tg, "mag": tg[::2] + 7, "sun": tg[::50] + 3, "gps": tg[::20]}
    slow_s, slow_r, _ = make()
    slow = screen_arrays(slow_s, arrays, log, fast=False)
    fast_s, fast_r, _ = make()

    def no_push(*a: object, **k: object) -> None:
        raise AssertionError("the per-sample screen ran on a clean flight")

    monkeypatch.setattr(fast_s, "push", no_push)
    fast = screen_arrays(fast_s, arrays, log)
    assert {k: v.tolist() for k, v in fast.items()} == {k: v.tolist() for k, v in slow.items()}
    assert all(v.size == arrays[k][0].size for k, v in fast.items())  # everything accepted
    assert fast_s.received == slow_s.received and fast_r.counts == slow_r.counts
    assert fast_s.gaps == slow_s.gaps and fast_s.last_status == slow_s.last_status
    assert _screen_state(fast_s) == _screen_state(slow_s)
    # each kind of defect sends the flight through the loop (and is caught there)
    for k, i, bad in (("gyro", 7, np.nan), ("gyro", 9, 1e3), ("sun", 3, 2000.0),
                      ("gps", 4, 95.0)):  # fmt: skip
        t, v = arrays[k]
        v2 = v.copy()
        v2[i, 0] = bad
        s, r, _ = make()
        got = screen_arrays(s, {**arrays, k: (t, v2)}, log)
        assert i not in got[k].tolist() and r.total() == 1, (k, bad)
    for k, i in (("mag", 5), ("gyro", 11)):
        t, v = arrays[k]
        t2 = t.copy()
        t2[i] = t2[i - 1]  # duplicate stamp
        s, r, _ = make()
        got = screen_arrays(s, {**arrays, k: (t2, v)}, {**log, k: t2})
        assert got[k].size == t.size - 1 and r.counts[k] == {"duplicate": 1}
    # a topic without samples (e.g. every message undecodable) is screened like the others
    empty = {**arrays, "sun": (np.zeros(0, np.int64), np.zeros((0, 1)))}
    for fast_path in (True, False):
        s, r, _ = make()
        got = screen_arrays(s, empty, {**log, "sun": np.zeros(0, np.int64)}, fast=fast_path)
        assert got["sun"].size == 0 and got["gyro"].size == n and r.total() == 0
    t, v = arrays["gyro"]
    t2 = np.concatenate([t[:100], t[100:] + 100 * DT])  # a flagged (not fatal) 0.5 s gap
    s, r, _ = make()
    got = screen_arrays(s, {**arrays, "gyro": (t2, v)}, {**log, "gyro": t2})
    assert s.gaps["count"] == 1 and got["gyro"].size == n
    # a last step held at the end (lost readings before the gyro's last one, a TAM reading
    # after a TAM hole, before or beyond the gyro's last stamp) is accepted, as by the loop,
    # and the flight stays in bulk
    tg_, vg = arrays["gyro"]
    tm, vm = arrays["mag"]
    cases = (
        ("gyro", tg_[:-2].tolist() + [int(tg_[-1])], vg[:-1]),
        ("mag", tm[:-1].tolist() + [int(tg_[-1]) + 4 * DT], vm),
        ("mag", tm[:-4].tolist() + [int(tm[-1])], vm[:-3]),
    )
    for k, t2l, v2 in cases:
        t2 = np.asarray(t2l, dtype=np.int64)
        res = []
        for fast_path in (True, False):
            s, r, _ = make()
            if fast_path:
                monkeypatch.setattr(s, "push", no_push)
            got = screen_arrays(s, {**arrays, k: (t2, v2)}, {**log, k: t2}, fast=fast_path)
            res.append(({q: g.tolist() for q, g in got.items()}, r.counts, _screen_state(s)))
        assert res[0] == res[1], k
        assert len(res[0][0][k]) == t2.size and res[0][1] == {}, k


def test_streaming_filter_with_validation_counts(capsys: pytest.CaptureFixture[str]) -> None:
    from rocket_ads.estimation import mekf

    cfg = mekf.FilterConfig()
    sf = StreamingFilter(cfg, validation=ValidationConfig(), names={"gyro": "imu/data_raw"})
    w = np.array([30.0, 0.0, 0.0])
    assert sf.add_gyro(T0, w)
    assert not sf.add_gyro(T0 + DT, [np.nan, 0, 0])
    assert not sf.add_gyro(T0 + 2 * DT, [80.0, 0, 0])
    assert sf.add_gyro(T0 + 3 * DT, w)
    assert sf.add_gyro(T0 + 3 * DT + 5 * 10**9, w)  # held
    assert sf.add_gyro(T0 + 4 * DT, w)
    # accepted on arrival; the scalar check rejects it once its stamp is final
    assert sf.add_mag(T0, [1e9, 0, 0], [2e4, 0, 4e4])
    sf.finish()
    summ = sf.summary()
    assert summ["received"]["gyro"] == 6
    assert summ["rejected"]["gyro"] == {"non_finite": 1, "saturated": 1, "stamp_jump": 1}
    assert summ["rejected"]["mag"] == {"field_magnitude": 1}
    ex = summ["rejection_examples"]["gyro"]["saturated"][0]
    assert "imu/data_raw" in ex and str(T0 + 2 * DT) in ex


def test_rejection_warnings_name_a_topic_above_one_percent() -> None:
    from rocket_ads.estimation.validation import rejection_warnings

    names = {"gyro": "imu/data_raw", "gps": "gps/fix"}
    first = {("gyro", "spike"): (1_120_996_800_000_000_000, "d")}
    assert rejection_warnings({"gyro": 1000}, {"gyro": {"spike": 10}}, names, first) == []
    (w,) = rejection_warnings({"gyro": 1000}, {"gyro": {"spike": 8, "saturated": 3}}, names, first)
    assert w.startswith("imu/data_raw: 11 of 1000 samples rejected (1.1 %): spike 8, saturated 3")
    assert "the first spike at stamp 1120996800000000000 ns (2005-07-10T12:00:00" in w
    assert "gyro_spike" in w  # what to check
    # a GPS without lock is routine: only its other rejections count
    assert rejection_warnings({"gps": 100}, {"gps": {"no_fix": 60}}, names) == []
    (g,) = rejection_warnings({"gps": 100}, {"gps": {"no_fix": 60, "out_of_range": 2}}, names)
    assert g.startswith("gps/fix: 2 of 100 samples rejected (2.0 %): out_of_range 2")
    # a false start is said whatever its share (the flight's start was cut), first
    (f,) = rejection_warnings({"gyro": 1000}, {"gyro": {"spike": 3, "false_start": 1}}, names)
    assert f.startswith("imu/data_raw: 4 of 1000 samples rejected (0.4 %): false_start 1, spike 3")
    assert "recorder's clock" in f
