"""Rerun telemetry: a short synthetic session saved to .rrd and read back with Rerun's reader.

The recording is read with ``rerun.chunk.RrdReader`` (the 0.46 reader; there is no
``rerun.dataframe`` in this version), chunk by chunk as arrow record batches, and what it
holds is compared with what was logged: entity paths, scalar values at given vehicle times,
the timeline's kind and unit, the attitude quaternion's convention (against scipy as an
independent judge of xyzw), the flow vectors, the image, the phase log.
"""
import math
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from rerun.chunk import RrdReader
from scipy.spatial.transform import Rotation

from flightmath import quaternion as quat
from groundstation.mission import Phase
from groundstation.telemetry import PHASE_INDEX, RerunTelemetry, parse_target
from groundstation.telemetry.rerun_log import DEFAULT_CONNECT_URL, TIMELINE

from .rrd_read import read_rrd, scalars, values

DT = 0.04
T0 = 12.5                                   # vehicle time of the first frame, s
W = [np.array([0.10, -0.05, 0.20]), np.array([0.12, -0.04, 0.25]), None,
     np.array([-0.30, 0.02, 0.31]), np.array([0.0, 0.5, 0.4])]   # None: an invalid frame
Q = quat.from_euler(0.1, -0.2, 0.7)         # body -> NED, scalar first
Q_D = quat.from_euler(-0.05, 0.08, 0.7)
POS = np.array([0.4, -0.3, -1.2])
PHASES = ["CONNECT", "HOVER", "HOVER", "LAND", Phase.TOUCHDOWN]


def _smooth_image(rng, shape=(480, 640)):
    """Seeded random texture, blurred so JPEG keeps it close (noise would not survive)."""
    img = rng.random((shape[0] // 8, shape[1] // 8)) * 255
    return cv2.GaussianBlur(cv2.resize(img, shape[::-1], interpolation=cv2.INTER_CUBIC),
                            (0, 0), 2).clip(0, 255).astype(np.uint8)


def _record(path, **kwargs):
    """The session: 5 ticks of everything, returns what was logged."""
    rng = np.random.default_rng(5)
    logged = {"images": [], "points": [], "next": []}
    with RerunTelemetry(f"save:{path}", blueprint=False, **kwargs) as tel:
        logged["fast"] = tel._send.fast
        for k, w in enumerate(W):
            t = T0 + k * DT
            img = _smooth_image(rng)
            pts = (rng.random((20, 2)) * [640, 480]).astype(np.float32)
            nxt = pts + rng.normal(0, 1.0, pts.shape).astype(np.float32)
            logged["images"].append(img)
            logged["points"].append(pts)
            logged["next"].append(nxt)
            tel.frame(t, img, pts, nxt)
            tel.flow(t, w, w is not None, 150 + k, 0.1 * k)
            tel.setpoint(t, [0.5, -0.3, 14.0 + k], Q_D, 14.5 + k)
            tel.attitude(t, Q, POS + k)
            tel.heights(t, sonar_m=1.2 + k, flow_m=None if k == 1 else 1.1 + k, true_m=1.25)
            tel.positions(t, est_ned=POS + k, true_ned=POS)
            tel.motors(t, [1500 + k, 1510, 1490, 1505])
            tel.link(t, SimpleNamespace(loss_fraction=0.01 * k, rx_bytes_per_s=3000.0 + k,
                                        tx_bytes_per_s=400.0, bad_data=k,
                                        rtt_last_s=None if k == 0 else 0.010 + 0.001 * k))
            tel.phase(t, PHASES[k])
    return logged


def times(n=len(W)):
    return [round(T0 + k * DT, 9) for k in range(n)]


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    path = tmp_path_factory.mktemp("rerun") / "x.rrd"
    logged = _record(path)
    return read_rrd(path), logged, path


def test_the_saved_file_is_complete_after_close(session):
    _, _, path = session
    reader = RrdReader(path)
    assert [r.application_id for r in reader.recordings()] == ["flowland"]
    reader.store()        # needs the footer: fails on a file whose writer did not finish


def test_entity_paths(session):
    rec, _, _ = session
    expected = {"camera/image", "camera/image/points", "camera/image/flow",
                "flow/w/x", "flow/w/y", "flow/w/z", "flow/valid", "flow/inliers",
                "flow/residual_px", "control/u/x", "control/u/y", "control/u/z",
                "control/thrust_n", "control/setpoint/roll_deg", "control/setpoint/pitch_deg",
                "control/setpoint/yaw_deg", "attitude/roll_deg", "world", "world/vehicle",
                "world/vehicle/thrust", "world/vehicle/model/arms", "world/vehicle/model/rotors",
                "height/sonar", "height/flow", "height/true", "position/est/x", "position/true/z",
                "world/position/est", "world/position/true", "motors/1", "motors/4",
                "link/loss", "link/rx_Bps", "link/tx_Bps", "link/rtt_ms", "link/bad_data",
                "mission/phase", "mission/phase_index"}
    assert {"/" + e for e in expected} <= set(rec)
    assert not [e for e in rec if "probe" in e]


def test_flow_scalars_at_vehicle_time(session):
    rec, _, _ = session
    ts = times()
    for axis, i in zip("xyz", range(3)):
        got = scalars(rec, f"flow/w/{axis}")
        want = {t: w[i] for t, w in zip(ts, W) if w is not None}
        assert got.keys() == want.keys()          # nothing at the invalid frame
        for t in want:
            assert got[t] == pytest.approx(want[t], abs=1e-12)
    assert scalars(rec, "flow/valid") == {t: float(w is not None) for t, w in zip(ts, W)}
    assert scalars(rec, "flow/inliers") == {t: 150.0 + k for k, t in enumerate(ts)}


def test_timeline_is_vehicle_time_in_seconds_and_the_only_one(session):
    rec, _, path = session
    assert sorted(scalars(rec, "flow/valid")) == times()
    for chunk in RrdReader(path).stream().to_chunks():
        assert set(chunk.timeline_names) <= {TIMELINE}     # no log_time / log_tick


def test_attitude_transform_is_the_logged_quaternion_in_xyzw(session):
    rec, _, _ = session
    quats = values(rec, "world/vehicle", "Transform3D:quaternion")
    trans = values(rec, "world/vehicle", "Transform3D:translation")
    assert sorted(round(t, 9) for t in quats) == times()
    for k, t in enumerate(sorted(quats)):
        xyzw = np.array(quats[t][0])
        wxyz = np.r_[xyzw[3], xyzw[:3]]
        assert np.allclose(wxyz, Q, atol=1e-6)
        # scipy reads xyzw: its rotation of the body x axis must be ours of e1 (R(q) e1).
        e1_scipy = Rotation.from_quat(xyzw).apply([1.0, 0.0, 0.0])
        assert np.allclose(e1_scipy, quat.to_matrix(Q)[:, 0], atol=1e-6)
        assert np.allclose(e1_scipy, quat.rotate(Q, np.array([1.0, 0.0, 0.0])), atol=1e-6)
        assert np.allclose(trans[t][0], POS + k, atol=1e-6)


def test_thrust_arrow_is_the_force_in_ned_axes(session):
    rec, _, _ = session
    inverse = values(rec, "world/vehicle/thrust", "Transform3D:quaternion")
    arrows = values(rec, "world/vehicle/thrust", "Arrows3D:vectors")
    for k, t in enumerate(sorted(arrows)):
        # the entity undoes the attitude, so its vector is in NED axes
        x, y, z, w = inverse[t][0]
        assert np.allclose(quat.mul(Q, np.array([w, x, y, z])), quat.identity(), atol=1e-6)
        force = -(14.5 + k) * quat.to_matrix(Q_D)[:, 2]
        assert np.allclose(arrows[t][0], 0.02 * force, atol=1e-5)
        assert arrows[t][0][2] < 0                 # up, in NED
    roll = scalars(rec, "control/setpoint/roll_deg")
    assert all(v == pytest.approx(np.degrees(-0.05)) for v in roll.values())


def test_flow_vectors_and_points_on_the_image(session):
    rec, logged, _ = session
    points = values(rec, "camera/image/points", "Points2D:positions")
    origins = values(rec, "camera/image/flow", "Arrows2D:origins")
    vectors = values(rec, "camera/image/flow", "Arrows2D:vectors")
    for k, t in enumerate(sorted(points)):
        pts, nxt = logged["points"][k], logged["next"][k]
        assert np.allclose(points[t], pts)
        assert np.allclose(origins[t], pts)
        assert np.allclose(vectors[t], 5.0 * (nxt - pts), atol=1e-4)   # scaled x5


def test_image_is_a_jpeg_of_the_frame(session):
    rec, logged, _ = session
    blobs = values(rec, "camera/image", "EncodedImage:blob")
    media = values(rec, "camera/image", "EncodedImage:media_type")
    assert len(blobs) == len(W)
    for k, t in enumerate(sorted(blobs)):
        assert media[t] == ["image/jpeg"]
        img = cv2.imdecode(np.frombuffer(bytes(blobs[t][0]), np.uint8), cv2.IMREAD_UNCHANGED)
        assert img.shape == (480, 640)
        assert np.abs(img.astype(int) - logged["images"][k]).mean() < 3.0


def test_heights_positions_motors_link(session):
    rec, _, _ = session
    ts = times()
    assert scalars(rec, "height/sonar") == pytest.approx({t: 1.2 + k for k, t in enumerate(ts)})
    assert sorted(scalars(rec, "height/flow")) == [t for k, t in enumerate(ts) if k != 1]
    assert scalars(rec, "position/est/z") == pytest.approx(
        {t: POS[2] + k for k, t in enumerate(ts)})
    pts = values(rec, "world/position/true", "Points3D:positions")
    assert all(np.allclose(p[0], POS) for p in pts.values())
    assert scalars(rec, "motors/1") == {t: 1500.0 + k for k, t in enumerate(ts)}
    rtt = scalars(rec, "link/rtt_ms")
    assert sorted(rtt) == ts[1:]                              # None: no point
    assert rtt[ts[2]] == pytest.approx(12.0)
    assert scalars(rec, "link/bad_data")[ts[3]] == 3.0


def test_phase_text_on_change_with_its_index(session):
    rec, _, _ = session
    texts = values(rec, "mission/phase", "TextLog:text")
    assert [v[0] for _, v in sorted(texts.items())] == ["CONNECT", "HOVER", "LAND", "TOUCHDOWN"]
    index = scalars(rec, "mission/phase_index")
    assert list(index.values()) == [PHASE_INDEX[n] for n in ("CONNECT", "HOVER", "LAND",
                                                             "TOUCHDOWN")]
    assert PHASE_INDEX == {p.value: i for i, p in enumerate(Phase)}


def test_world_is_ned_and_the_model_static(session):
    rec, _, _ = session
    (t, row), = rec["/world"]
    # Rerun's ViewDir codes: Up 1, Down 2, Right 3, Left 4, Forward 5, Back 6 -> FRD
    assert t is None and row["ViewCoordinates:xyz"] == [[5, 3, 2]]
    arms = values(rec, "world/vehicle/model/arms", "LineStrips3D:strips", static=True)
    (strips,) = arms.values()
    assert len(strips) == 4
    assert np.allclose(strips[0][1], [0.27, 0.0, 0.0])    # rotor 1 forward (+x)
    assert np.allclose(strips[3][1], [0.0, 0.27, 0.0])    # rotor 4 right (+y)


def _same_recordings(a, b):
    assert set(a) == set(b)
    for entity in a:
        if entity.startswith("/__"):          # recording properties: start time differs
            continue
        assert [t for t, _ in a[entity]] == [t for t, _ in b[entity]], entity
        for (_, ra), (_, rb) in zip(a[entity], b[entity]):
            assert ra == rb, entity


def test_public_and_fast_paths_record_the_same(tmp_path, session):
    fast, logged, _ = session
    assert logged["fast"]                     # the session above did use the fast path
    slow_logged = _record(tmp_path / "slow.rrd", fast_log=False)
    assert not slow_logged["fast"]
    _same_recordings(fast, read_rrd(tmp_path / "slow.rrd"))


def test_a_failing_fast_path_falls_back_to_rr_log(tmp_path, monkeypatch):
    path = tmp_path / "fallback.rrd"
    with RerunTelemetry(f"save:{path}", blueprint=False) as tel:
        tel.flow(1.0, [1.0, 2.0, 3.0], True, 100, 0.1)

        def broken(*args, **kwargs):
            raise TypeError("rerun internals changed")
        monkeypatch.setattr(tel._send, "_send", broken)
        tel.flow(2.0, [4.0, 5.0, 6.0], True, 100, 0.1)
        tel.attitude(2.0, Q, POS)
        assert not tel._send.fast
    rec = read_rrd(path)
    assert scalars(rec, "flow/w/z") == {1.0: 3.0, 2.0: 6.0}
    (xyzw,), = values(rec, "world/vehicle", "Transform3D:quaternion").values()
    assert np.allclose(np.r_[xyzw[3], xyzw[:3]], Q, atol=1e-6)


def test_image_every_and_raw_grey(tmp_path):
    rng = np.random.default_rng(2)
    imgs = [rng.integers(0, 256, (48, 64), dtype=np.uint8) for _ in range(5)]
    path = tmp_path / "every.rrd"
    with RerunTelemetry(f"save:{path}", image_every=2, jpeg_quality=None, blueprint=False) as tel:
        for k, img in enumerate(imgs):
            tel.frame(k * DT, img)
    rec = read_rrd(path)
    buffers = values(rec, "camera/image", "Image:buffer")
    assert sorted(round(t, 9) for t in buffers) == [0.0, round(2 * DT, 9), round(4 * DT, 9)]
    for t, k in zip(sorted(buffers), (0, 2, 4)):
        assert np.array_equal(np.array(buffers[t][0], np.uint8).reshape(48, 64), imgs[k])


def test_two_recorders_do_not_interfere(tmp_path):
    a = RerunTelemetry(f"save:{tmp_path / 'a.rrd'}", blueprint=False)
    b = RerunTelemetry(f"save:{tmp_path / 'b.rrd'}", blueprint=False)
    a.flow(1.0, [1.0, 2.0, 3.0], True, 100, 0.1)
    b.flow(2.0, [4.0, 5.0, 6.0], True, 100, 0.1)
    a.close()
    b.close()
    assert scalars(read_rrd(tmp_path / "a.rrd"), "flow/w/x") == {1.0: 1.0}
    assert scalars(read_rrd(tmp_path / "b.rrd"), "flow/w/x") == {2.0: 4.0}


# -- parse_target -------------------------------------------------------------------------------
def test_parse_target_kinds(tmp_path):
    assert parse_target("spawn") == ("spawn", None)
    assert parse_target("connect") == ("connect", DEFAULT_CONNECT_URL)
    assert parse_target("connect:10.0.0.5:9000") == ("connect", "rerun+http://10.0.0.5:9000/proxy")
    assert parse_target("connect:viewer") == ("connect", "rerun+http://viewer:9876/proxy")
    url = "rerun+http://127.0.0.1:9877/proxy"
    assert parse_target(f"connect:{url}") == ("connect", url)
    assert parse_target("connect:rerun+https://h:1") == ("connect", "rerun+https://h:1/proxy")
    path = str(tmp_path / "f.rrd")
    assert parse_target(f"save:{path}") == ("save", path)


@pytest.mark.parametrize("spec", ["x", "", "save", "spawn:1", "Connect", "connect:",
                                  "connect:h:port", "connect:h:0", "connect:h:70000",
                                  "connect:rerun+http://h:1/other", "connect:rerun+http://",
                                  "save:", "save:flight.txt", "save:/no/such/folder/f.rrd"])
def test_parse_target_rejects(spec):
    with pytest.raises(ValueError) as err:
        parse_target(spec)
    msg = str(err.value)
    assert msg.startswith("--rerun: expected spawn, connect[:ADDR] or save:PATH.rrd, got ")
    assert repr(spec) in msg


def test_bad_options_are_refused(tmp_path):
    with pytest.raises(ValueError, match="image_every"):
        RerunTelemetry(f"save:{tmp_path / 'a.rrd'}", image_every=0)
    with pytest.raises(ValueError, match="jpeg_quality"):
        RerunTelemetry(f"save:{tmp_path / 'a.rrd'}", jpeg_quality=0)


def test_targets_open_the_matching_sink(tmp_path, monkeypatch):
    import rerun as rr
    calls = []
    monkeypatch.setattr(rr.RecordingStream, "connect_grpc",
                        lambda self, url=None, **kw: calls.append(("connect", url)))
    monkeypatch.setattr(rr.RecordingStream, "spawn",
                        lambda self, **kw: calls.append(("spawn", None)))
    for spec in ("connect:10.1.2.3:9000", "spawn"):
        tel = RerunTelemetry(spec)        # with the default blueprint
        tel.flow(0.0, [1.0, 2.0, 3.0], True, 100, 0.1)
        tel.close(timeout_s=1.0)
    assert calls == [("connect", "rerun+http://10.1.2.3:9000/proxy"), ("spawn", None)]
    with RerunTelemetry(("save", str(tmp_path / "tuple.rrd"))) as tel:   # parsed form, blueprint
        tel.flow(0.5, [1.0, 2.0, 3.0], True, 100, 0.1)
    assert scalars(read_rrd(tmp_path / "tuple.rrd"), "flow/w/y") == {0.5: 2.0}


def test_the_flow_pipeline_hands_over_its_tracked_points(tmp_path):
    from flightmath.camera import CameraParams
    from groundstation.flow import FlowPipeline

    from .flow_scene import Motion, renderer_for

    motion = Motion(1.5, v_ned=(0.5, 0, 0))
    rend = renderer_for(motion.height_m)
    pipe = FlowPipeline(CameraParams())
    assert pipe.process(rend.render(motion, 0.0), 0.0, motion.attitude(0.0)) is None
    est = pipe.process(rend.render(motion, DT), DT, motion.attitude(DT))
    assert est.valid
    assert est.points_px.shape == est.next_points_px.shape == (est.n_tracked, 2)
    # 0.5 m/s at 1.5 m, level camera looking down: every point moves fx v dt / d pixels.
    shift = np.linalg.norm(est.next_points_px - est.points_px, axis=1)
    expected = CameraParams().fx_px * 0.5 * DT / 1.5
    assert np.median(shift) == pytest.approx(expected, rel=0.1)
    dark = pipe.process(np.zeros((480, 640), np.uint8), 2 * DT, motion.attitude(2 * DT))
    assert not dark.valid and dark.points_px is None          # tracking never ran
    path = tmp_path / "pipe.rrd"
    with RerunTelemetry(f"save:{path}", blueprint=False) as tel:
        tel.frame(est.t_s, None, est.points_px, est.next_points_px)
    got = values(read_rrd(path), "camera/image/flow", "Arrows2D:vectors")
    (vectors,) = got.values()
    assert np.allclose(vectors, 5.0 * (est.next_points_px - est.points_px), atol=1e-4)


# -- the view laid out for tuning (issue 14) ----------------------------------------------------
# The unit of every plotted quantity, restated here from what each one is (not imported from
# rerun_log, whose own table is what is being checked).
ANGLE = [f"{p}/{a}_deg" for p in ("attitude", "control/setpoint", "attitude/true")
         for a in ("roll", "pitch", "yaw")]
UNIT_OF = {
    **{f"flow/w/{a}": "1/s" for a in "xyz"}, "flow/w_star": "1/s", "gains/k_h": "1/s",
    **{e: "m" for e in ("height/sonar", "height/flow", "height/true", "height/ideal")},
    **{f"position/{w}/{a}": "m" for w in ("est", "true") for a in "xyz"},
    **{e: "deg" for e in ANGLE},
    "control/thrust_n": "N", **{f"control/{k}/{a}": "N" for k in ("u", "integral") for a in "xyz"},
    "control/saturation/tilt": "on/off", "control/saturation/thrust": "on/off",
    "flow/valid": "on/off", "vehicle/armed": "on/off",
    "control/thrust_frac": "fraction of max thrust", "link/loss": "fraction of packets",
    "gains/height_scale": "gain factor", "flow/tracked": "points", "flow/inliers": "points",
    "link/bad_data": "bad packets", "flow/residual_px": "px", "flow/condition": "cond",
    **{f"motors/{i}": "us" for i in range(1, 5)}, "latency/frame_ms": "ms", "link/rtt_ms": "ms",
    "link/rx_Bps": "B/s", "link/tx_Bps": "B/s", "mission/phase_index": "phase",
}


def _tuning_session(path):
    """A landing's worth of every input the tuning panels take, saved with the blueprint."""
    gains = SimpleNamespace(ki_n=(0.5, 0.6, 2.0))
    with RerunTelemetry(f"save:{path}") as tel:          # with the default (tuning) blueprint
        tel.configure(gains=gains)
        for k in range(8):
            t = T0 + k * DT
            land = k >= 3
            row = {"est_t_s": t, "phase": "LAND" if land else "HOVER", "n_tracked": 200 - k,
                   "condition": 40.0 + k, "reason": "" if k % 4 else "only 12 points tracked (< 30)",
                   "int_x": 0.1 * k, "int_y": -0.2, "int_z": 0.0, "tilt_clamped": k == 5,
                   "thrust_clamped": False, "thrust_frac": 0.4, "height_scale": 0.9,
                   "k_h_1_s": 2.5 if land else None, "w_star_1_s": 0.1 if land else None,
                   "sonar_h_m": 1.0 - 0.01 * k, "sonar_m": 1.0, "latency_s": 0.06 + 0.001 * k,
                   "mode": "GUIDED_NOGPS" if k else "ALT_HOLD", "armed": k < 7}
            tel.take(row)
            tel.flow(t, W[k % len(W)], W[k % len(W)] is not None, 150 + k, 0.1)
            tel.setpoint(t, [0.5, -0.3, 14.0], Q_D, 14.5)
            tel.attitude(t, Q)
            tel.heights(t, sonar_m=1.0, flow_m=1.0, true_m=1.0)
            tel.positions(t, est_ned=POS, true_ned=POS)
            tel.truth(t, POS + [0.0, 0.0, -0.01 * k], (1.0, 2.0), 0.3 + 0.01 * k, (0.1, -0.2, 0.7))
            tel.motors(t, [1500, 1510, 1490, 1505])
            tel.link(t, SimpleNamespace(loss_fraction=0.0, rx_bytes_per_s=3000.0,
                                        tx_bytes_per_s=400.0, bad_data=0,
                                        rtt_last_s=0.0 if k < 4 else 0.02))
            tel.phase(t, row["phase"])
        tel.status_text(T0 + DT, 4, "PreArm: compass not calibrated")
        tel.frame(T0, _smooth_image(np.random.default_rng(1)))
    return gains


@pytest.fixture(scope="module")
def tuning(tmp_path_factory):
    path = tmp_path_factory.mktemp("tuning") / "t.rrd"
    gains = _tuning_session(path)
    return read_rrd(path), path, gains


def _blueprint_views(path):
    """{view id: {"kind", "name", "contents"}} from the blueprint store saved in the .rrd."""
    reader = RrdReader(path)
    (store,) = reader.blueprints()
    views = {}
    for chunk in reader.stream(store=store).to_chunks():
        batch = chunk.to_record_batch()
        cols = {n: batch.column(n).to_pylist() for n in batch.schema.names
                if n.startswith(("ViewBlueprint:", "ViewContents:"))}
        parts = chunk.entity_path.strip("/").split("/")
        if parts[0] != "view":
            continue
        v = views.setdefault(parts[1], {})
        if "ViewBlueprint:class_identifier" in cols:
            v["kind"] = cols["ViewBlueprint:class_identifier"][-1][0]
            v["name"] = cols["ViewBlueprint:display_name"][-1][0]
        if "ViewContents:query" in cols:
            v["contents"] = cols["ViewContents:query"][-1]
    return views


def test_every_plot_holds_one_unit(tuning):
    rec, path, _ = tuning
    views = _blueprint_views(path)
    series = [v for v in views.values() if v.get("kind") == "TimeSeries"]
    assert len(series) >= 20
    plotted = set()
    for v in series:
        entities = v["contents"]
        assert all("*" not in e and not e.startswith(("+", "-")) for e in entities), v
        units = {UNIT_OF[e] for e in entities}
        assert len(units) == 1, f"view {v['name']!r} mixes {units}"
        plotted |= set(entities)
    # every scalar the recording holds is in some plot (nothing recorded out of sight)
    scalar_entities = {e[1:] for e, rows in rec.items()
                       if any("Scalars:scalars" in r for _, r in rows)}
    assert scalar_entities <= plotted, scalar_entities - plotted
    # the complaints, one by one
    with_w = [v for v in series if "flow/w/z" in v["contents"]]
    assert with_w and all("flow/w_star" in v["contents"] for v in with_w)          # w vs w*
    assert not any("flow/inliers" in v["contents"] for v in with_w)
    for axis in ("roll", "pitch"):                            # estimate beside setpoint
        assert any({f"attitude/{axis}_deg", f"control/setpoint/{axis}_deg"} <= set(v["contents"])
                   for v in series)
    assert not any("control/thrust_n" in v["contents"] and
                   "control/setpoint/roll_deg" in v["contents"] for v in series)
    assert not any("link/rx_Bps" in v["contents"] and
                   ({"link/loss", "link/rtt_ms"} & set(v["contents"])) for v in series)
    kinds = {v.get("kind") for v in views.values()}
    assert {"2D", "3D", "TextLog", "TimeSeries"} <= kinds


def test_tuning_panels_from_the_step_rows(tuning):
    rec, _, gains = tuning
    ts = times(8)
    integral = scalars(rec, "control/integral/x")
    assert integral == pytest.approx({t: gains.ki_n[0] * 0.1 * k for k, t in enumerate(ts)})
    assert scalars(rec, "control/integral/y")[ts[0]] == pytest.approx(0.6 * -0.2)
    assert scalars(rec, "flow/w_star") == {t: 0.1 for t in ts[3:]}
    # the ideal descent h0 e^(-w* (t - t0)) from the first LAND row, h0 its sonar height
    ideal = scalars(rec, "height/ideal")
    assert sorted(ideal) == ts[3:]
    for t in ts[3:]:
        assert ideal[t] == pytest.approx(0.97 * math.exp(-0.1 * (t - ts[3])), rel=1e-9)
    assert scalars(rec, "control/saturation/tilt") == {t: float(k == 5) for k, t in enumerate(ts)}
    assert scalars(rec, "latency/frame_ms") == pytest.approx(
        {t: 60.0 + k for k, t in enumerate(ts)})
    assert scalars(rec, "gains/k_h") == {t: 2.5 for t in ts[3:]}
    assert scalars(rec, "flow/tracked") == {t: 200.0 - k for k, t in enumerate(ts)}
    modes = [row["TextLog:text"][0] for t, row in rec["/vehicle/mode"] if "TextLog:text" in row]
    assert modes[:2] == ["mode ALT_HOLD", "armed"] and "mode GUIDED_NOGPS" in modes
    assert modes[-1] == "disarmed"
    reasons = values(rec, "flow/reason", "TextLog:text")
    assert [v[0] for v in reasons.values()] == ["only 12 points tracked (< 30)"] * 2  # k=0, 4
    (status,) = values(rec, "vehicle/status", "TextLog:text").values()
    assert status == ["PreArm: compass not calibrated"]
    assert values(rec, "vehicle/status", "TextLog:level") == {round(T0 + DT, 9): ["WARN"]} or \
        list(values(rec, "vehicle/status", "TextLog:level").values()) == [["WARN"]]


def test_rtt_of_exactly_zero_is_not_plotted(tuning):
    rec, _, _ = tuning
    assert sorted(scalars(rec, "link/rtt_ms")) == times(8)[4:]


def test_the_vehicle_and_the_deck_where_the_truth_puts_them(tuning):
    rec, _, _ = tuning
    ts = times(8)
    trans = values(rec, "world/vehicle", "Transform3D:translation")
    last = trans[max(trans)][0]
    assert np.allclose(last, POS + [0.0, 0.0, -0.07], atol=1e-6)
    deck = values(rec, "world/deck", "Transform3D:translation")
    for k, t in enumerate(ts):
        assert np.allclose(deck[t][0], [1.0, 2.0, -(0.3 + 0.01 * k)], atol=1e-6)   # NED: up is -z
    (box,) = values(rec, "world/deck", "Boxes3D:half_sizes", static=True).values()
    assert np.allclose(box[0][:2], [0.6, 0.6])
    strips = values(rec, "world/trail", "LineStrips3D:strips")
    # every 5th placement: the estimate first (no truth yet), then the truth of steps 0-3
    want = [POS] + [POS + [0.0, 0.0, -0.01 * k] for k in range(4)]
    assert np.allclose(strips[min(strips)][0], want, atol=1e-6)
    # the estimated position is drawn in the same frame: the deck-relative value moved by the deck
    est = values(rec, "world/position/est", "Points3D:positions")
    assert np.allclose(est[ts[5]][0], POS + [1.0, 2.0, -0.34], atol=1e-6)
    roll = scalars(rec, "attitude/true/roll_deg")
    assert roll[ts[0]] == pytest.approx(math.degrees(0.1))


def test_the_camera_pinhole_on_its_mount(tuning):
    from flightmath.camera import CameraParams
    rec, _, _ = tuning
    cam = CameraParams()
    (k,) = values(rec, "world/vehicle/camera", "Pinhole:image_from_camera", static=True).values()
    # Rerun stores the 3x3 matrix column-major
    assert np.allclose(np.array(k[0]).reshape(3, 3).T, cam.matrix)
    (r,) = values(rec, "world/vehicle/camera", "Transform3D:mat3x3", static=True).values()
    assert np.allclose(np.array(r[0]).reshape(3, 3).T, cam.r_body_from_camera)
    # a camera looking down: its optical axis (camera z) is body +z
    assert np.allclose(cam.r_body_from_camera @ [0, 0, 1], [0, 0, 1])
    assert "/world/vehicle/camera/image" in rec


def test_legends_name_the_series(tuning):
    rec, _, _ = tuning
    names = {e: v[0] for e, v in ((e, values(rec, e[1:], "SeriesLines:names", static=True))
                                  for e in rec) for v in v.values()}
    assert names["/flow/w/z"] == "w_z" and names["/flow/w_star"] == "w*"
    assert names["/control/setpoint/roll_deg"] == "roll setpoint"
    assert names["/attitude/roll_deg"] == "roll estimate"
