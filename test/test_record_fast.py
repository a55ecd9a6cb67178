"""Fast record paths: byte-identical MCAP writes, vectorised innovation codec, streamed reading."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rocket_ads import bag_io, record
from rocket_ads.estimation import mekf
from rocket_ads.estimation.streaming import StreamingFilter, feed
from rocket_ads.simulation import load_scenario, simulate

CFG = mekf.FilterConfig(reinit_check_s=5.0)


def _write_bag(path: Path, msgs: list[tuple[int, int, bytes]], fast: bool, comp: bool) -> bytes:
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    ts = bag_io.typestore()
    w = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP)
    if comp:
        w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
    w.open()
    conns = [
        w.add_connection("/a", "std_msgs/msg/String", typestore=ts),
        w.add_connection("/b", record.STEP_MSGTYPE, typestore=ts),
    ]
    fw = record.FastMcapWrite.of(w) if fast else None
    if fast:
        assert fw is not None
    for c, t, data in msgs:
        if fw is not None:
            fw.write(conns[c], t, data)
        else:
            w.write(conns[c], t, data)
    w.close()
    return next(path.glob("*.mcap")).read_bytes()


@pytest.mark.parametrize("comp", [False, True])
def test_fast_mcap_write_is_byte_identical_to_rosbags(tmp_path: Path, comp: bool) -> None:
    rng = np.random.default_rng(3)
    msgs = []
    t = 1_000_000_000_000
    for _ in range(900):  # ~2.5 MB: several chunks; times not monotone
        t += int(rng.integers(-3_000_000, 10_000_000))
        size = int(rng.choice([5, 149, 4285, 7000]))
        msgs.append((int(rng.integers(0, 2)), t, rng.bytes(size)))
    ref = _write_bag(tmp_path / "ref" / "bag", msgs, fast=False, comp=comp)
    new = _write_bag(tmp_path / "new" / "bag", msgs, fast=True, comp=comp)
    assert len(ref) > 2**21
    assert new == ref
    # the bag reads back with rosbags with the same messages and counts
    with bag_io.BagReader(tmp_path / "new" / "bag") as r:
        got = [(t, raw) for _, t, raw in r.raw_messages()]
    assert sorted(got) == sorted((t, d) for _, t, d in msgs)


def test_fast_path_only_for_mcap(tmp_path: Path) -> None:
    from rosbags.rosbag2 import StoragePlugin, Writer

    w = Writer(tmp_path / "s", version=9, storage_plugin=StoragePlugin.SQLITE3)
    w.open()
    try:
        assert record.FastMcapWrite.of(w) is None
    finally:
        w.close()


def test_innovation_codec_matches_rosbags() -> None:
    rng = np.random.default_rng(1)
    ts = bag_io.typestore()
    k = 7
    t = 1_120_996_800_000_000_000 + rng.integers(0, 10**12, size=k)
    step = rng.integers(0, 2**31, size=k)
    nis = rng.normal(size=k)
    nis[2] = np.nan
    used = rng.random(k) < 0.5
    nu3, S3 = rng.normal(size=(k, 3)), rng.normal(size=(k, 3, 3))
    nu1, S1 = rng.normal(size=k), rng.random(k)
    tam = record.encode_innovations(0, t, step, nu3, S3, nis, used)
    dss = record.encode_innovations(1, t, step, nu1, S1, nis, used)
    assert tam.shape == (k, 149) and dss.shape == (k, 69)
    for j in range(k):
        a = record._innovation_raw(ts, int(t[j]), 0, int(step[j]), nu3[j], S3[j], nis[j], used[j])
        b = record._innovation_raw(
            ts, int(t[j]), 1, int(step[j]), nu1[j : j + 1], S1[j : j + 1], nis[j], used[j]
        )
        assert tam[j].tobytes() == a and dss[j].tobytes() == b
    # decode: vectorised == message by message == the inputs
    raws = [tam[0].tobytes(), dss[0].tobytes(), dss[1].tobytes()] + [r.tobytes() for r in tam[1:]]
    raws += [r.tobytes() for r in dss[2:]]
    fast = record._decode_innovations(raws, ts)
    slow = record._decode_innovations_slow(raws, ts)
    assert fast.keys() == slow.keys()
    for key in fast:
        assert fast[key].shape == slow[key].shape, key
        assert fast[key].dtype == slow[key].dtype, key
        assert np.array_equal(fast[key], slow[key], equal_nan=True), key
    assert np.array_equal(fast["tam_t_ns"], t) and np.array_equal(fast["dss_step"], step)
    assert np.array_equal(fast["tam_S"], S3) and np.array_equal(fast["dss_nu"], nu1)
    assert np.array_equal(fast["tam_nis"], nis, equal_nan=True)
    assert np.array_equal(fast["dss_used"], used)
    # an odd message (big-endian CDR) falls back to the per-message decoder
    odd = bytes(ts.serialize_cdr(ts.deserialize_cdr(raws[0], record.INNOVATION_MSGTYPE),
                                 record.INNOVATION_MSGTYPE, little_endian=False))  # fmt: skip
    mixed = record._decode_innovations([*raws, odd], ts)
    assert mixed["tam_t_ns"].size == k + 1 and mixed["tam_t_ns"][-1] == t[0]


def _random_steps(n: int, rng: np.random.Generator) -> list[bytes]:
    P = rng.normal(size=(n, 29, 29))
    fl: dict[str, Any] = {
        k: rng.normal(size=(n, w))
        for k, w in (("q_minus", 4), ("cal_minus", 26), ("q_plus", 4), ("cal_plus", 26),
                     ("dx_plus", 29), ("w_hat", 3), ("gyro", 3))
    }  # fmt: skip
    fl["P_plus"] = P + np.swapaxes(P, 1, 2)
    fl["step_nis"] = rng.normal(size=n)
    t = 10**18 + 5_000_000 * np.arange(n, dtype=np.int64)
    raws = record.encode_steps(
        0, t, rng.random(n) < 0.7, np.arange(n) // 2, fl, rng.integers(0, 4, n)
    )
    return [r.tobytes() for r in raws]


def test_step_sink_blocks_and_odd_layouts_match_decode_steps() -> None:
    rng = np.random.default_rng(5)
    ts = bag_io.typestore()
    raws = _random_steps(23, rng)
    # two steps re-serialised big-endian (other length / layout): decoded by rosbags
    for j in (4, 17):
        msg = ts.deserialize_cdr(raws[j], record.STEP_MSGTYPE)
        raws[j] = bytes(ts.serialize_cdr(msg, record.STEP_MSGTYPE, little_endian=False))
    ref = record._decode_steps_slow(raws, ts)
    sink = record._StepSink(len(raws) + 3, ts, "test", block=5)
    for raw in raws:
        sink.add(memoryview(raw))
    out = sink.result()
    for key, v in ref.items():
        assert out[key].shape == v.shape and np.array_equal(out[key], v, equal_nan=True), key
    full = record._StepSink(2, ts, "test")
    full.add(raws[0])
    full.add(raws[1])
    with pytest.raises(bag_io.BagError, match="more steps"):
        full.add(raws[2])


@pytest.fixture(scope="module")
def rec_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    f = simulate(load_scenario("imef", {"duration_s": 12, "dss": {"sun_from_s": 2.0}}), seed=4)
    inp = mekf.prepare_inputs(f)
    path = tmp_path_factory.mktemp("rec") / "rec"
    with record.RecordWriter(path, flush_steps=50) as w:
        w.write_meta(int(f.gyro_t_ns[0]), {"kind": "open", "config": record.config_to_dict(CFG)})
        w.add_topic("/truth/attitude", "geometry_msgs/msg/QuaternionStamped")
        store = bag_io.typestore()
        T = store.types
        for k in range(0, f.truth.t_ns.size, 7):  # pass-through, written before the steps
            sec, nsec = divmod(int(f.truth.t_ns[k]), 10**9)
            msg = T["geometry_msgs/msg/QuaternionStamped"](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id="eci"
                ),
                quaternion=T["geometry_msgs/msg/Quaternion"](*f.truth.q[k]),
            )
            w.write_msg("/truth/attitude", int(f.truth.t_ns[k]), msg,
                        "geometry_msgs/msg/QuaternionStamped")  # fmt: skip
        sf = StreamingFilter(CFG, on_steps=w.write_chunk)
        feed(sf, inp, advance_every=500, window_ns=20_000_000)
        w.write_meta(int(f.gyro_t_ns[-1]), {"kind": "end", "complete": True,
                                             "config": record.config_to_dict(CFG)})  # fmt: skip
    return path


def test_fast_reader_equals_rosbags_reader(rec_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    fast = record.read_record(rec_path)
    assert record._mcap_storage_file(rec_path) is not None
    monkeypatch.setattr(record, "_mcap_storage_file", lambda p: None)
    slow = record.read_record(rec_path)
    assert fast.size == slow.size > 1000
    for name in ("t_ns", "is_gyro", "gyro_index", "gyro", "q_minus", "cal_minus", "q_plus",
                 "cal_plus", "dx_plus", "P_plus", "phi_top", "q_top", "q_diag", "w_hat",
                 "step_nis", "step_dof", "tam_t_ns", "tam_step", "tam_nu", "tam_S", "tam_nis",
                 "tam_used", "dss_t_ns", "dss_step", "dss_nu", "dss_S", "dss_nis",
                 "dss_used"):  # fmt: skip
        a, b = getattr(fast, name), getattr(slow, name)
        assert a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True), name
    assert fast.metas == slow.metas and fast.complete and slow.complete
    assert fast.extra.keys() == slow.extra.keys() == {"/truth/attitude"}
    assert fast.extra["/truth/attitude"] == slow.extra["/truth/attitude"]
    assert fast.P_plus.flags.c_contiguous and fast.P_plus.flags.writeable


def test_reader_detects_a_count_mismatch(rec_path: Path, tmp_path: Path) -> None:
    import shutil

    work = tmp_path / "rec"
    shutil.copytree(rec_path, work)
    meta = work / "metadata.yaml"
    text = meta.read_text()
    # claim one innovation more than stored
    with bag_io.BagReader(work) as r:
        n = r.topics[record.TOPIC_INNOVATION].count
    key = f"message_count: {n}\n"
    assert key in text
    meta.write_text(text.replace(key, f"message_count: {n + 1}\n", 1))
    with pytest.raises(bag_io.BagError, match="index lists"):
        record.read_record(work)
