"""State record: CDR codec vs rosbags, round trip vs the batch FilterResult, interrupted runs."""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from rocket_ads import bag_io, record
from rocket_ads.estimation import mekf
from rocket_ads.estimation.discretization import discretize
from rocket_ads.estimation.streaming import StreamingFilter, feed
from rocket_ads.simulation import load_scenario, simulate

CFG = mekf.FilterConfig(reinit_check_s=5.0)
FIELDS = mekf.step_field_names()


@pytest.fixture(scope="module")
def run() -> tuple[mekf.FilterInputs, mekf.FilterResult]:
    f = simulate(load_scenario("imef", {"duration_s": 20, "dss": {"sun_from_s": 3.0}}), seed=2)
    inp = mekf.prepare_inputs(f)
    return inp, mekf.run_filter(inp, CFG)


def write_record(
    path: Path,
    inp: mekf.FilterInputs,
    *,
    storage: str = "mcap",
    snapshot_at: float | None = None,
    snapshot: Path | None = None,
    fail_at: float | None = None,
    cfg: mekf.FilterConfig = CFG,
    linearisation: mekf.Linearisation | None = None,
) -> record.RecordWriter:
    """Stream the flight through the filter into a record (optionally copy it mid-run, as a
    killed process leaves it, or raise mid-run)."""
    w = record.RecordWriter(path, storage=storage, flush_steps=100)

    def hook(n: int, total: int) -> None:
        if snapshot_at is not None and snapshot is not None and n == int(snapshot_at * total):
            shutil.copytree(path, snapshot)
        if fail_at is not None and n == int(fail_at * total):
            raise RuntimeError("simulated failure")

    with w:
        w.write_meta(int(inp.gyro_t_ns[0]), {"kind": "open", "config": record.config_to_dict(cfg)})
        sf = StreamingFilter(cfg, on_steps=w.write_chunk, linearisation=linearisation)
        feed(sf, inp, advance_every=50, window_ns=20_000_000, on_sample=hook)
        w.write_meta(
            int(sf.latest_t_ns),
            {"kind": "end", "complete": True, "config": record.config_to_dict(cfg), **sf.summary()},
        )
    return w


def compare_prefix(rec: Any, ref: mekf.FilterResult, n: int, full: bool) -> None:
    for name in FIELDS:
        a, b = getattr(rec, name), getattr(ref, name)
        if name.startswith(("tam_", "dss_")):
            m = int(np.count_nonzero(getattr(ref, name[:4] + "step") < n))
            a, b = a[:m], b[:m]
        else:
            b = b[:n]
        if not full and name in ("phi_top", "q_top", "q_diag"):
            a, b = a[:-1], b[:-1]  # the last step of a cut record has no successor
        assert a.shape == b.shape, name
        assert np.array_equal(a, b, equal_nan=True), name


def test_step_codec_matches_rosbags() -> None:
    rng = np.random.default_rng(0)
    n = 5
    P = rng.normal(size=(n, 29, 29))
    P = P + np.swapaxes(P, 1, 2)
    fl = {
        k: rng.normal(size=(n, w))
        for k, w in (
            ("q_minus", 4),
            ("cal_minus", 26),
            ("q_plus", 4),
            ("cal_plus", 26),
            ("dx_plus", 29),
            ("w_hat", 3),
            ("gyro", 3),
        )
    }
    fl["P_plus"] = P
    fl["sens_plus"] = rng.normal(size=(n, 29, 3))
    fl["step_nis"] = np.array([1.5, np.nan, 0.0, 2.0, 1e300])
    t = np.array([1_120_996_800_000_000_001 + 5_000_000 * k for k in range(n)], dtype=np.int64)
    isg = np.array([True, False, True, True, False])
    gi = np.array([7, 7, 8, 9, 9])
    dof = np.array([4, 0, 3, 1, 3])
    raws = record.encode_steps(11, t, isg, gi, fl, dof)
    ts = bag_io.typestore()
    for k in range(n):
        msg = ts.deserialize_cdr(raws[k].tobytes(), record.STEP_MSGTYPE)
        assert msg.step == 11 + k and bool(msg.is_gyro) == isg[k] and msg.gyro_index == gi[k]
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t[k]
        assert msg.header.frame_id == "body" and msg.dof == dof[k]
        iu = np.triu_indices(29)
        assert np.array_equal(msg.p_plus, P[k][iu])
        assert np.array_equal(msg.q_plus, fl["q_plus"][k])
        assert np.array_equal(msg.sens_plus, fl["sens_plus"][k].ravel())  # row-major 29 x 3
        # byte-identical to the rosbags serializer
        assert bytes(ts.serialize_cdr(msg, record.STEP_MSGTYPE)) == raws[k].tobytes()
    dec = record.decode_steps([r.tobytes() for r in raws])
    assert np.array_equal(dec["P_plus"], P) and np.array_equal(dec["t_ns"], t)
    assert np.array_equal(dec["sens_plus"], fl["sens_plus"])
    assert np.array_equal(dec["step_nis"], fl["step_nis"], equal_nan=True)
    slow = record._decode_steps_slow([r.tobytes() for r in raws], ts)
    for k, v in dec.items():
        assert np.array_equal(v, slow[k], equal_nan=True), k


def test_steps_written_before_the_sensitivity_read_as_nan(tmp_path: Path) -> None:
    """A record from before ``sens_plus`` (4,285-byte steps, its own embedded FilterStep
    definition): read through that definition, every field as written and ``sens_plus``
    NaN (the products then consider no field error), in the block decoder (fast path) as in
    the message-by-message one."""
    pkg = Path(record.__file__).parent / "msg"
    old = tmp_path / "msg"
    shutil.copytree(pkg, old)
    text = (old / "FilterStep.msg").read_text().splitlines()
    keep, skip = [], False
    for line in text:
        if line.startswith("float64[87] sens_plus"):
            skip = True
            continue
        if skip and line.startswith(" "):  # its comment lines
            continue
        skip = False
        keep.append(line)
    (old / "FilterStep.msg").write_text("\n".join(keep) + "\n")
    store = bag_io.make_typestore(old)
    T = store.types
    rng = np.random.default_rng(3)
    msgs = []
    for k in range(3):
        msgs.append(
            T[record.STEP_MSGTYPE](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](
                        sec=1_120_996_800, nanosec=5_000_000 * k
                    ),
                    frame_id="body",
                ),
                step=k,
                is_gyro=True,
                gyro_index=k,
                q_minus=rng.normal(size=4),
                cal_minus=rng.normal(size=26),
                q_plus=rng.normal(size=4),
                cal_plus=rng.normal(size=26),
                dx_plus=rng.normal(size=29),
                p_plus=rng.normal(size=435),
                w_hat=rng.normal(size=3),
                gyro=rng.normal(size=3),
                nis=float(k),
                dof=3,
            )  # fmt: skip
        )
    raws = [bytes(store.serialize_cdr(m, record.STEP_MSGTYPE)) for m in msgs]
    assert all(len(r) == 4285 for r in raws)
    sink = record._StepSink(3, store, "test")
    for r in raws:
        sink.add(r)  # one by one: each through the bag's own definition
    assert record.STEP_BYTES_V1 == 4285
    block = record._StepSink(3, store, "test")  # a chunk's rows at once: the block decoder
    block.add_rows(np.stack([np.frombuffer(r, dtype=np.uint8) for r in raws]))
    for dec in (sink.result(), block.result(), record.decode_steps(raws, store)):
        assert np.isnan(dec["sens_plus"]).all() and dec["sens_plus"].shape == (3, 29, 3)
        assert np.array_equal(dec["q_plus"], np.stack([m.q_plus for m in msgs]))
        assert np.array_equal(dec["step_nis"], [0.0, 1.0, 2.0])
        iu = np.triu_indices(29)
        assert np.array_equal(dec["P_plus"][1][iu], msgs[1].p_plus)


def test_round_trip_equals_filter_result(tmp_path: Path, run: tuple) -> None:
    inp, ref = run
    path = tmp_path / "rec"
    w = write_record(path, inp)
    rec = record.read_record(path)
    assert rec.complete and not rec.recovered and rec.size == ref.t_ns.size
    compare_prefix(rec, ref, ref.t_ns.size, full=True)
    # this writer's meta does not say what the TAM-bias slots hold: read as MODEL.md's b (a
    # record from before the filter's c = Sm b coordinates); the estimator node says "output"
    assert rec.bias_coordinates == "model"
    # Phi/Q rebuilt with the filter's kernel: bit-identical; the numpy twin agrees closely
    assert np.array_equal(rec.phi_top, ref.phi_top) and np.array_equal(rec.q_top, ref.q_top)
    dt = np.diff(rec.t_ns) * 1e-9
    pt, qt, qd = discretize(rec.w_hat[:-1], rec.gyro[:-1], dt, rec.qc)
    np.testing.assert_allclose(pt, ref.phi_top[:-1], rtol=1e-12, atol=1e-16)
    np.testing.assert_allclose(qd, ref.q_diag[:-1], rtol=1e-14, atol=0)
    assert np.array_equal(rec.qc, ref.qc) and np.array_equal(rec.active, ref.active)
    assert rec.config.reinit_check_s == CFG.reinit_check_s
    assert [m["kind"] for m in rec.metas] == ["open", "end"]
    # size: ~4.3 kB FilterStep + innovations + MCAP overhead per step
    size = sum(p.stat().st_size for p in path.iterdir())
    per_step = size / rec.size
    print(f"\nrecord: {rec.size} steps, {size} bytes, {per_step:.0f} B/step")
    assert record.STEP_BYTES == 4981 and 4981 < per_step < 5900
    assert w.counts["/ads/record/step"] == rec.size


def test_record_decodes_with_a_fresh_anyreader(tmp_path: Path, run: tuple) -> None:
    """The custom definitions are embedded: rosbags' AnyReader decodes them unaided."""
    from rosbags.highlevel import AnyReader

    inp, ref = run
    path = tmp_path / "rec"
    write_record(path, inp)
    with AnyReader([path]) as r:
        conns = [c for c in r.connections if c.topic == record.TOPIC_STEP]
        assert conns and conns[0].msgtype == record.STEP_MSGTYPE
        for k, (c, t, raw) in enumerate(r.messages(connections=conns)):
            msg = r.deserialize(raw, c.msgtype)
            assert msg.step == k and t == ref.t_ns[k]
            assert np.array_equal(msg.q_plus, ref.q_plus[k])
            if k == 10:
                break
        inn = [c for c in r.connections if c.topic == record.TOPIC_INNOVATION]
        c, t, raw = next(r.messages(connections=inn))
        msg = r.deserialize(raw, c.msgtype)
        assert msg.sensor in (0, 1) and len(msg.nu) in (1, 3)


def test_exception_mid_run_leaves_a_readable_record(tmp_path: Path, run: tuple) -> None:
    inp, ref = run
    path = tmp_path / "rec"
    with pytest.raises(RuntimeError, match="simulated"):
        write_record(path, inp, fail_at=0.8)
    rec = record.read_record(path)
    assert not rec.complete and not rec.recovered
    assert 0 < rec.size < ref.t_ns.size
    compare_prefix(rec, ref, rec.size, full=False)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_killed_writer_is_recovered(tmp_path: Path, run: tuple, storage: str) -> None:
    """A copy taken mid-run is what SIGKILL leaves: no metadata.yaml, no MCAP summary."""
    inp, ref = run
    path, snap = tmp_path / "rec", tmp_path / "killed"
    write_record(path, inp, storage=storage, snapshot_at=0.85, snapshot=snap)
    assert not (snap / "metadata.yaml").exists()
    with pytest.raises(bag_io.BagError):
        record.read_record(snap, auto_recover=False)
    rec = record.read_record(snap)
    assert rec.recovered and not rec.complete and rec.size > 0
    compare_prefix(rec, ref, rec.size, full=False)
    full = record.read_record(path)
    assert full.size == ref.t_ns.size
    # flushed every 100 steps: at most that many of the steps computed so far are lost
    print(f"\n{storage}: recovered {rec.size} steps")


def test_hard_truncation_inside_a_chunk(tmp_path: Path, run: tuple) -> None:
    """Cut the MCAP file at an arbitrary byte: everything up to the last complete step."""
    inp, ref = run
    path, snap = tmp_path / "rec", tmp_path / "killed"
    write_record(path, inp, snapshot_at=0.9, snapshot=snap)
    f = next(snap.glob("*.mcap"))
    data = f.read_bytes()
    for cut in (len(data) - 1, len(data) - 3000, int(len(data) * 0.7) + 17):
        work = tmp_path / f"cut{cut}"
        shutil.copytree(snap, work)
        g = next(work.glob("*.mcap"))
        g.write_bytes(data[:cut])
        rec = record.read_record(work)
        assert rec.recovered and rec.size > 0
        compare_prefix(rec, ref, rec.size, full=False)
    # a cut inside the last chunk keeps more than the chunks before it
    counts = record.recover(tmp_path / f"cut{len(data) - 1}")
    assert counts["/ads/record/step"] >= rec.size


def test_gyro_regressor_codec_matches_rosbags() -> None:
    """``ads/record/gyro_regressor`` rows are rosbags' Vector3Stamped bytes; both decoders
    (the fixed layout and rosbags for any other frame) give the stamps and vectors back."""
    rng = np.random.default_rng(1)
    t = np.array([1_120_996_800_000_000_001 + 5_000_000 * k for k in range(4)], dtype=np.int64)
    v = rng.normal(size=(4, 3))
    rows = record.encode_gyro_reg(t, v)
    ts = bag_io.typestore()
    T = ts.types
    for k in range(4):
        msg = ts.deserialize_cdr(rows[k].tobytes(), record.VECTOR3_STAMPED_MSGTYPE)
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == t[k]
        assert msg.header.frame_id == "body"
        assert (msg.vector.x, msg.vector.y, msg.vector.z) == tuple(v[k])
        assert bytes(ts.serialize_cdr(msg, record.VECTOR3_STAMPED_MSGTYPE)) == rows[k].tobytes()
    got_t, got_v = record._decode_gyro_reg([r.tobytes() for r in rows], ts)
    assert np.array_equal(got_t, t) and np.array_equal(got_v, v)
    other = T[record.VECTOR3_STAMPED_MSGTYPE](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=5, nanosec=7), frame_id="imu_link"
        ),
        vector=T["geometry_msgs/msg/Vector3"](x=1.0, y=-2.0, z=0.5),
    )
    raw = bytes(ts.serialize_cdr(other, record.VECTOR3_STAMPED_MSGTYPE))
    got_t, got_v = record._decode_gyro_reg([rows[0].tobytes(), raw], ts)
    assert got_t.tolist() == [t[0], 5 * 10**9 + 7]
    assert np.array_equal(got_v[1], [1.0, -2.0, 0.5]) and np.array_equal(got_v[0], v[0])


def test_record_keeps_a_regressor_the_gyro_cannot_give_back(tmp_path: Path, run: tuple) -> None:
    """``gyro_regressor: smoothed``: the streamed record stores the linearisation's regressor
    per step, so the transitions it rebuilds are the batch filter's to the bit; a record cut
    anywhere still reads (each regressor is written before its step)."""
    inp, _ = run
    cfg = CFG.with_changes(gyro_regressor="smoothed")
    first = mekf.run_filter(inp, cfg)
    lin = mekf.Linearisation(first.t_ns, first.cal_plus, inp.gyro_t_ns, inp.gyro * 0.9 + 1e-3)
    ref = mekf.run_filter(inp, cfg, linearisation=lin)
    path, snap = tmp_path / "rec", tmp_path / "killed"
    w = write_record(path, inp, cfg=cfg, linearisation=lin, snapshot_at=0.9, snapshot=snap)
    rec = record.read_record(path)
    assert w.counts[record.TOPIC_GYRO_REG] == rec.size == ref.t_ns.size
    compare_prefix(rec, ref, ref.t_ns.size, full=True)
    plain = mekf.run_filter(inp, cfg)
    assert not np.array_equal(plain.phi_top, ref.phi_top)
    data = next(snap.glob("*.mcap")).read_bytes()
    for cut in (len(data) - 1, len(data) - 2000, int(len(data) * 0.6) + 29):
        work = tmp_path / f"cut{cut}"
        shutil.copytree(snap, work)
        next(work.glob("*.mcap")).write_bytes(data[:cut])
        part = record.read_record(work)
        assert part.recovered and part.size > 0
        compare_prefix(part, ref, part.size, full=False)


def test_regressor_written_before_its_step_and_checked_on_reading(
    tmp_path: Path, run: tuple
) -> None:
    """Each regressor message goes to the storage before its step (a record cut between the
    two keeps a regressor too many, never a step without one); reading accepts a spare one
    and refuses steps without one, naming the topic."""
    inp, _ = run
    cfg = CFG.with_changes(gyro_regressor="smoothed")
    first = mekf.run_filter(inp, cfg)
    lin = mekf.Linearisation(first.t_ns, first.cal_plus, inp.gyro_t_ns, inp.gyro * 0.9)
    chunks = feed(StreamingFilter(cfg, linearisation=lin), inp, advance_every=50)
    meta = {"kind": "open", "config": record.config_to_dict(cfg)}

    def written(path: Path, chunk_list: list[Any], extra_t: int | None = None) -> list[str]:
        seq: list[str] = []
        with record.RecordWriter(path) as w:
            assert w._fast is not None
            inner = w._fast.write

            def spy(conn: Any, t: int, data: Any) -> None:
                seq.append(next(k for k, c in w._conns.items() if c is conn))
                inner(conn, t, data)

            w._fast.write = spy  # type: ignore[method-assign]
            w.write_meta(int(inp.gyro_t_ns[0]), meta)
            for c in chunk_list:
                w.write_chunk(c)
            if extra_t is not None:
                w.write_raw(record.TOPIC_GYRO_REG, extra_t, record.encode_gyro_reg(
                    np.array([extra_t]), np.zeros((1, 3)))[0].data)  # fmt: skip
        return seq

    seq = written(tmp_path / "a", chunks, extra_t=int(chunks[-1].t_ns[-1]) + 1)
    steps_regs = [s for s in seq if s in (record.TOPIC_STEP, record.TOPIC_GYRO_REG)]
    assert steps_regs[:4] == [record.TOPIC_GYRO_REG, record.TOPIC_STEP] * 2
    assert all(a != b for a, b in zip(steps_regs[:-1:2], steps_regs[1::2]))
    rec = record.read_record(tmp_path / "a")  # one regressor more than steps: fine
    assert rec.size == sum(c.size for c in chunks)
    # a chunk without its regressors after chunks with them: refused
    from dataclasses import replace

    broken = [*chunks[:-1], replace(chunks[-1], gyro_reg=None)]
    written(tmp_path / "b", broken)
    with pytest.raises(bag_io.BagError, match="gyro_regressor.*cover"):
        record.read_record(tmp_path / "b")


def test_config_dict_round_trip() -> None:
    cfg = mekf.FilterConfig.six_state(s_tam=250.0, gyro_regressor="previous")
    d = record.config_to_dict(cfg)
    back = record.config_from_dict(d)
    assert np.array_equal(back.active, cfg.active) and back.s_tam == 250.0
    assert np.array_equal(back.qc(), cfg.qc()) and d["qc"] == cfg.qc().tolist()
    assert back.gyro_regressor == "previous" and np.array_equal(back.T0, cfg.T0)


def test_recover_rejects_garbage(tmp_path: Path) -> None:
    (tmp_path / "x").mkdir()
    with pytest.raises(bag_io.BagError):
        record.recover(tmp_path / "x")
    (tmp_path / "x" / "x.mcap").write_bytes(b"not an mcap")
    with pytest.raises(bag_io.BagError):
        record.recover(tmp_path / "x")


class _SignalAtCount(dict):  # type: ignore[type-arg]
    """The writer's message counts, sending ``signum`` to this process just before the
    ``at``-th count of connection ``cid`` is stored (and giving its handler time to run):
    the moment a signal lands after a message's bytes and before the writer counts it."""

    def __init__(self, base: dict[int, int], cid: int, at: int, signum: int) -> None:
        super().__init__(base)
        self.cid, self.at, self.signum, self.sent = cid, at, signum, False

    def __setitem__(self, key: int, value: int) -> None:
        if key == self.cid and value == self.at and not self.sent:
            import os

            self.sent = True
            os.kill(os.getpid(), self.signum)
            for _ in range(1000):  # the handler runs between bytecodes
                pass
        super().__setitem__(key, value)


@pytest.mark.parametrize("where", ["step", "meta"])
def test_interrupt_inside_a_write_keeps_the_record_whole(
    tmp_path: Path, run: tuple[mekf.FilterInputs, mekf.FilterResult], where: str
) -> None:
    """SIGTERM landing inside a record write (rocket-ads process under a scheduler's kill)
    is raised after the write (``interrupts.deferred_interrupts``): the closed record's
    index agrees with its file and the smoother's reader takes it.  (Before: one message
    more in the file than in metadata.yaml, which the reader refused.)"""
    import signal

    from rocket_ads.interrupts import Interrupted, interrupt_signals

    inp, ref = run
    path = tmp_path / "rec"
    w = record.RecordWriter(path, flush_steps=100).open()
    topic = record.TOPIC_STEP if where == "step" else record.TOPIC_META
    cid = w._conns[topic].id
    counts = _SignalAtCount(w._w.counts, cid, 700 if where == "step" else 2, signal.SIGTERM)
    w._w.counts = counts
    if w._fast is not None:
        w._fast._counts = counts
    sf = StreamingFilter(CFG, on_steps=w.write_chunk)
    with pytest.raises(Interrupted) as info, interrupt_signals():
        w.write_meta(int(inp.gyro_t_ns[0]), {"kind": "open", "config": record.config_to_dict(CFG)})
        feed(sf, inp, advance_every=50, window_ns=20_000_000)
        w.write_meta(int(sf.latest_t_ns), {"kind": "end", "complete": True})
    assert counts.sent and info.value.signum == signal.SIGTERM
    w.close()
    with bag_io.open_reader(path) as r:
        n = r.verify()  # the count of every topic against the index
    assert n["/" + topic.lstrip("/")] == counts[cid] >= (700 if where == "step" else 2)
    rec = record.read_record(path)
    assert rec.size == w.steps > 0
    compare_prefix(rec, ref, rec.size, full=False)


def test_record_rebuilds_the_held_noise_of_frame_losses(tmp_path: Path, run: tuple) -> None:
    """Readings lost in bursts: the record's rebuilt transitions are the filter's (the held-
    reading noise scale from the steps' gyro flags and the meta's hold_dt_ns)."""
    from dataclasses import replace

    inp, _ = run
    t = inp.gyro_t_ns
    keep = np.ones(t.size, bool)
    for a in range(400, t.size - 20, 700):
        keep[a : a + 8] = False
    keep |= np.isin(t, inp.sun_t_ns)
    km = ~np.isin(inp.mag_t_ns, t[~keep])
    lossy = replace(inp, gyro_t_ns=t[keep], gyro=inp.gyro[keep], mag_t_ns=inp.mag_t_ns[km],
                    mag=inp.mag[km], B_eci=inp.B_eci[km])  # fmt: skip
    ref = mekf.run_filter(lossy, CFG)
    write_record(tmp_path / "rec", lossy)
    rec = record.read_record(tmp_path / "rec")
    assert rec.metas[-1]["hold_dt_ns"] == 5e6
    assert np.array_equal(rec.phi_top, ref.phi_top) and np.array_equal(rec.q_top, ref.q_top)
    _, q_plain, _ = record.rebuild_transitions(rec.t_ns, rec.w_hat, rec.gyro, rec.qc)
    assert not np.array_equal(q_plain, ref.q_top)  # without the scale: other numbers


def test_record_knows_the_reading_held_at_its_first_step(tmp_path: Path, run: tuple) -> None:
    """The first step a sun reading 1.3 ms after a gyro stamp, the readings after it lost,
    and no pre-start gyro recorded (pre_start_s 0): the record's rebuilt first transition is
    still the filter's (the held reading's stamp from the meta's held_t0_ns)."""
    from dataclasses import replace

    inp, _ = run
    sun_t = inp.sun_t_ns + 1_300_000
    t = inp.gyro_t_ns
    k = int(np.searchsorted(t, sun_t[0]))
    keep = np.ones(t.size, bool)
    keep[k : k + 8] = False  # a hole right after the start
    km = ~np.isin(inp.mag_t_ns, t[~keep])
    lossy = replace(inp, sun_t_ns=sun_t, gyro_t_ns=t[keep], gyro=inp.gyro[keep],
                    mag_t_ns=inp.mag_t_ns[km], mag=inp.mag[km], B_eci=inp.B_eci[km])  # fmt: skip
    ref = mekf.run_filter(lossy, CFG)
    assert ref.t_ns[0] == sun_t[0] and not ref.is_gyro[0]
    path = tmp_path / "rec"
    with record.RecordWriter(path) as w:
        w.write_meta(int(t[0]), {"kind": "open", "config": record.config_to_dict(CFG)})
        sf = StreamingFilter(CFG, on_steps=w.write_chunk, pre_start_s=0.0)
        feed(sf, lossy, advance_every=50, window_ns=20_000_000)
        w.write_meta(int(sf.latest_t_ns), {"kind": "end", "complete": True, **sf.summary()})
    rec = record.read_record(path)
    assert rec.metas[-1]["held_t0_ns"] == int(t[k - 1])
    assert np.array_equal(rec.q_top[:3], ref.q_top[:3]) and np.array_equal(rec.q_top, ref.q_top)


@pytest.mark.parametrize("dark", [False, True])
def test_record_rebuilds_the_transition_across_a_lost_hole(
    tmp_path: Path, run: tuple, dark: bool
) -> None:
    """A re-acquisition after a lost gyro hole (reacquire_deg): the record's meta names it
    and its rebuilt transitions are the filter's (RESET_VAR across the hole).  ``dark``: no
    sun reading for 11 s after the hole (at 5 s, in the start's NIS watch), so a lost
    stretch comes first and the re-acquisition is late (RESET_VAR into both; the record's
    ``lost`` meta)."""
    from dataclasses import replace

    inp, _ = run
    a = int(inp.gyro_t_ns[0]) + (5_000_000_000 if dark else 12_000_000_000)
    b = a + 500_000_000

    def keep(t: np.ndarray) -> np.ndarray:
        return (t < a) | (t >= b)

    kg, km, ks = keep(inp.gyro_t_ns), keep(inp.mag_t_ns), keep(inp.sun_t_ns)
    lossy = replace(
        inp, gyro_t_ns=inp.gyro_t_ns[kg], gyro=inp.gyro[kg], mag_t_ns=inp.mag_t_ns[km],
        mag=inp.mag[km], B_eci=inp.B_eci[km], sun_t_ns=inp.sun_t_ns[ks], sun=inp.sun[ks],
        S_eci=inp.S_eci[ks], sun_ok=None if inp.sun_ok is None else inp.sun_ok[ks],
    )  # fmt: skip
    if dark:
        k = (lossy.sun_t_ns < b) | (lossy.sun_t_ns >= b + 11_000_000_000)
        lossy = replace(lossy, sun_t_ns=lossy.sun_t_ns[k], sun=lossy.sun[k],
                        S_eci=lossy.S_eci[k],
                        sun_ok=None if lossy.sun_ok is None else lossy.sun_ok[k])  # fmt: skip
    cfg = CFG.with_changes(reacquire_deg=0.5)
    ref = mekf.run_filter(lossy, cfg)
    assert len(ref.reacquired) == 1 and len(ref.lost_stretches) == int(dark)
    write_record(tmp_path / "rec", lossy, cfg=cfg)
    rec = record.read_record(tmp_path / "rec")
    (meta,) = rec.metas[-1]["reacquired"]
    assert meta["t_ns"] == ref.reacquired[0].t_ns
    assert [x["t_ns"] for x in rec.metas[-1]["lost"]] == [x.t_ns for x in ref.lost_stretches]
    assert np.array_equal(rec.phi_top, ref.phi_top) and np.array_equal(rec.q_top, ref.q_top)
    for t in [meta["t_ns"]] + [x.t_ns for x in ref.lost_stretches]:
        kb = int(np.searchsorted(rec.t_ns, t))
        assert rec.q_top[kb - 1, 0, 0] >= 0.99 * mekf.RESET_VAR


def test_record_gathers_the_holes_of_a_record_without_its_end() -> None:
    """record.gathered: the end meta's list where there is one, else the holes metas' (and
    the started one's), which a record cut short still has."""
    metas = [
        {"kind": "open"},
        {"kind": "started", "hole_var": [[1, 0.1, 0.2, 0.3]], "reacquired": []},
        {"kind": "holes", "hole_var": [[5, 1.0, 1.0, 1.0]], "reacquired": [{"t_ns": 7}]},
        {"kind": "holes", "hole_var": [], "reacquired": [{"t_ns": 9}]},
    ]
    assert record.gathered(metas, "hole_var") == [[1, 0.1, 0.2, 0.3], [5, 1.0, 1.0, 1.0]]
    assert record.gathered(metas, "reacquired") == [{"t_ns": 7}, {"t_ns": 9}]
    end = {"kind": "end", "hole_var": [[5, 1.0, 1.0, 1.0]], "reacquired": [{"t_ns": 9}]}
    assert record.gathered([*metas, end], "reacquired") == [{"t_ns": 9}]
    steps = record.reset_steps(np.array([5, 7, 8, 9]), [{"t_ns": 7}, {"t_ns": 9}])
    assert steps is not None and steps.tolist() == [False, True, False, True]
