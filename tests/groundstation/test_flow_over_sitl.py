"""Video and telemetry from the emulator process into the flow pipeline:
frames over the SITL video socket, attitude at each frame's capture time from
the MAVLink telemetry buffer, exactly the paths the mission will use.  The
vehicle takes off in ALT_HOLD on an RC override (as the mission does) and the
flow is compared with the emulator's ground truth side channel."""
import threading
import time

import numpy as np

from flightmath.camera import CameraParams
from flightmath.mavlink_codec import mavlink as M
from groundstation.flow.pipeline import FlowPipeline
from groundstation.link.client import VehicleClient
from groundstation.sitl import TruthRecorder
from groundstation.video.sources import open_source
import pytest

pytestmark = pytest.mark.slow   # a real-time flight of the emulator process


def test_flow_in_flight_matches_truth(emulator):
    truth = TruthRecorder()
    em, _, port = emulator("--seed", "21", "--video", "0", "--truth-udp", str(truth.port))
    video = em.ports["video"]
    cam = CameraParams()
    try:
        with VehicleClient(f"{port},57600") as gcs:
            gcs.wait_heartbeat(timeout_s=5)
            gcs.request_streams()
            override = [1100]
            stop = threading.Event()

            def rc():   # the override must be refreshed (it expires after 1 s)
                while not stop.is_set():
                    gcs.send(M.MAVLink_rc_channels_override_message(1, 1, 0, 0, override[0],
                                                                    0, 0, 0, 0, 0))
                    time.sleep(0.2)
            threading.Thread(target=rc, daemon=True).start()
            time.sleep(1.3)
            assert gcs.set_mode("ALT_HOLD") == 0
            assert gcs.arm() == 0
            override[0] = 1750                      # climb at ~0.6 m/s
            time.sleep(1.6)
            override[0] = 1500                      # hold the sonar height
            source = open_source(f"sitl:{video}", cam)
            pipe = FlowPipeline(cam)
            # 4 s of flow; on a loaded host (a core eaten elsewhere) the pipeline may
            # fall behind the camera and skip frames, so go on until 60 frames were
            # estimated over consecutive frames (or 12 s).
            pairs, t0 = [], time.monotonic()
            while time.monotonic() - t0 < 4.0 or (
                    time.monotonic() - t0 < 12.0
                    and sum(not e.reason.startswith("frame interval") for e, _ in pairs) < 60):
                frame = source.read(timeout_s=1.0)
                if frame is None:
                    continue
                att = gcs.attitude_at(frame.t_host_s)
                if att is None:
                    continue
                skew = gcs.host_to_vehicle_s(frame.t_host_s) - frame.t_vehicle_s
                est = pipe.process(frame.image, frame.t_host_s, att[0])
                if est is not None:
                    pairs.append((est, frame.t_vehicle_s - est.dt_s / 2))
            source.close()
            stop.set()
            gcs.disarm(force=True)
    finally:
        truth.close()
    assert abs(skew) < 0.05, skew                  # video and telemetry share one time line
    # A pair of frames further apart than max_dt_s (frames the host skipped) is
    # rightly refused, and says so; the pipeline is judged on consecutive frames.
    judged = [(e, t) for e, t in pairs if not e.reason.startswith("frame interval")]
    valid = [(e, t) for e, t in judged if e.valid]
    assert len(valid) >= 0.9 * len(judged) > 50
    table = truth.table()
    errs, heights = [], []
    for est, t in valid:
        k = int(np.argmin(np.abs(table["t"] - t)))
        assert abs(table["t"][k] - t) < 0.03
        d = -table["pos"][k, 2] - table["deck"][k, 0]       # camera (at the CoM) to the deck
        w_true = (table["vel"][k] - np.array([0, 0, -table["deck"][k, 1]])) / d
        errs.append(est.w_ned - w_true)
        heights.append(d)
    errs = np.array(errs)
    rms = np.sqrt((errs ** 2).mean(axis=0))
    print(f"in flight at {np.mean(heights):.2f} m: flow rms error {rms} 1/s over {len(errs)} frames")
    assert np.mean(heights) > 0.5                   # it flew
    assert rms[0] < 0.03 and rms[1] < 0.03 and rms[2] < 0.05
