"""Ready means ready: every kernel the emulator flies with, compiled before it says so.

numba compiles lazily.  On a cold cache the first tick of the 100 Hz loop
would take ~20 s (world, sensors, observer, mixer, contact) and the first
frame a few more (the renderer): a ground station that connected on the
``link:`` line waited for a heartbeat that did not come.  So before the
emulator prints its ports it flies a throw-away copy of itself -- its own
configs, a new world and firmware, a private camera pose -- through
everything a mission does: boot and gyro calibration, arming on the sticks,
ALT_HOLD take-off, GUIDED_NOGPS attitude setpoints over MAVLink, LAND and the
touchdown, with the deck of the scenario's world beneath.  Nothing of the
real run is touched (its world, firmware, random generators and camera
state are built separately), so warm or cold the run is the same.

:func:`flightmath._jit.compiled_signatures` taken after the warm-up and again
at exit is in the emulator's summary (``jit_compiles_after_ready``): the
mission tests hold it at 0.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from flightmath.mavlink_codec import make_codec, mavlink
from flightmath.quaternion import from_euler
from flightmath.warmup import compile_shared_kernels

from .firmware.config import MODE_GUIDED_NOGPS
from .firmware.endpoint import Endpoint
from .firmware.observer import KINDS
from .firmware.param_table import ParamStore
from .sitl import PilotInput, Sitl, demo_script

M = mavlink
_GCS = (255, 190)


def _gcs_bytes(codec, t_s: float, mode_at_s: float, land_at_s: float) -> bytes:
    """What a ground station sends in one tick of the warm-up flight."""
    msgs = []
    if abs(t_s - round(t_s)) < 1e-6:
        msgs.append(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
        msgs.append(M.MAVLink_timesync_message(0, int(t_s * 1e9)))
    if abs(t_s - mode_at_s) < 1e-6:
        msgs.append(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                                   M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                                   MODE_GUIDED_NOGPS, 0, 0, 0, 0, 0))
        msgs.append(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                   M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20000,
                                                   0, 0, 0, 0, 0))
    if mode_at_s <= t_s < land_at_s and round(t_s * 100) % 4 == 0:
        q = from_euler(0.02 * math.sin(t_s), -0.02, 0.0)
        msgs.append(M.MAVLink_set_attitude_target_message(int(t_s * 1000), 1, 1, 0b00000111,
                                                          [float(x) for x in q], 0.0, 0.0, 0.0,
                                                          0.45))
    return b"".join(codec.encode(m) for m in msgs)


def warm_up(vehicle, firmware, world, sensors, camera=None) -> float:
    """Fly the throw-away mission (module docstring); return the seconds it took."""
    start = time.perf_counter()
    compile_shared_kernels()
    sitl = Sitl(vehicle, firmware, world, sensors, seed=0, realtime=False)
    endpoint = Endpoint(sitl.firmware, ParamStore.open(firmware, None))
    sitl.attach_endpoint(endpoint)
    codec = make_codec(*_GCS)
    script = demo_script(hover_s=1.0)
    mode_at = script[3].until_s             # after the ALT_HOLD climb: fly setpoints
    land_at = script[4].until_s
    for seg in script:
        while sitl.world.t_s < seg.until_s - 1e-9:
            t = sitl.world.t_s
            rx = _gcs_bytes(codec, t, mode_at, land_at)
            sitl.step(seg.pilot if t < mode_at or t >= land_at else
                      PilotInput(throttle=0.5, mode_switch=0.0), rx)
            if camera is not None and round(t * 100) % 50 == 0:
                tr = sitl.world.truth
                camera.warm_up(tr.position_ned_m[-1], tr.q[-1], t, sitl.world.platform)
    if camera is not None:
        camera.warm_up(np.array([0.0, 0.0, -1.0]), from_euler(0.0, 0.0, 0.0), 0.0,
                       sitl.world.platform)
    # OBS_TYPE may be set in flight: every observer kind's kernels too (a second of ticks each).
    for kind in KINDS:
        if kind != firmware.observer.kind:
            other = dataclasses.replace(firmware, observer=dataclasses.replace(firmware.observer,
                                                                                kind=kind))
            s = Sitl(vehicle, other, world, sensors, seed=0, realtime=False)
            for _ in range(100):
                s.step(PilotInput())
    return time.perf_counter() - start
