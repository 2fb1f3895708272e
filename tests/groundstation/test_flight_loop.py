"""The flight loop in process: a scripted frame source and flow, the real
VehicleClient over a fake link, a scripted vehicle behind it (tests/fake_vehicle.py).

What is checked is what went out on the link, decoded by pymavlink's own
parser, against physics and the mission's rules -- not the loop's internals:
the mission's command sequence up to the flow hover, the hover setpoint's
direction and size (scipy's Rotation as the quaternion oracle: hovering, the
thrust's vertical part carries the weight; flow northward, the thrust leans
south), a single bad frame ridden out on the last setpoint, a run of them
handing over to ALT_HOLD, and the operator's commands.
"""
import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import flowland_configs
from flightmath.params import load
from flightmath.vehicle import GRAVITY_M_S2, Vehicle
from groundstation.control.flow_control import FlowGains
from groundstation.flight import FlightLoop
from groundstation.link.client import VehicleClient
from groundstation.mission import MissionParams, Phase
from tests.fake_vehicle import FakeLink, ScriptedSource, ScriptedVehicle, SteppedClock

FRAME_S = 0.04


class ScriptedFlow:
    """The flow pipeline's answer is the test's: ``w`` (NED, 1/s), or invalid."""

    def __init__(self):
        self.w = np.zeros(3)
        self.valid = True
        self.calls = []

    def process(self, image, t_s, q):
        self.calls.append((t_s, np.array(q)))
        return SimpleNamespace(valid=self.valid, reason=None if self.valid else "scripted",
                               t_s=t_s, w_ned=self.w.copy() if self.valid else None)


@pytest.fixture
def rig():
    clock, link = SteppedClock(), FakeLink()
    vehicle_side = ScriptedVehicle(link, clock)
    client = VehicleClient(transport=link, clock=clock, ticker=False, timesync_hz=10.0)
    vehicle = load(flowland_configs.path("vehicle.toml"), Vehicle)
    flow = ScriptedFlow()
    loop = FlightLoop(client, ScriptedSource(clock), flow, vehicle, FlowGains(),
                      MissionParams(mission="hover", hover_s=60.0), lockstep=True, log_rows=None)

    def step(n=1):
        """``n`` frames; after each, the vehicle reads what the step sent."""
        for _ in range(n):
            clock.t += FRAME_S
            vehicle_side.frame()
            client.wait_rx_bytes(vehicle_side.sent)
            assert loop.step()
            vehicle_side.take()

    rig = SimpleNamespace(clock=clock, vehicle_side=vehicle_side, client=client, loop=loop,
                          flow=flow, vehicle=vehicle, step=step)
    yield rig
    client.close()


def _until(rig, phase: Phase, max_steps: int = 200) -> int:
    for i in range(max_steps):
        if rig.loop.state.phase == phase:
            return i
        rig.step()
    raise AssertionError(f"no {phase} in {max_steps} frames; phase {rig.loop.state.phase}, "
                         f"log {rig.loop.state.log[-5:]}")


def _to_hover(rig):
    _until(rig, Phase.ARM)
    _until(rig, Phase.TAKEOFF)                 # armed by the vehicle script
    rig.vehicle_side.sonar_m = 0.5             # off the deck: CLIMB on flow
    _until(rig, Phase.CLIMB)
    rig.vehicle_side.sonar_m = 1.0             # at the take-off height: HOVER
    _until(rig, Phase.HOVER)


def _setpoints(rig):
    return [m for m in rig.vehicle_side.received if m.get_type() == "SET_ATTITUDE_TARGET"]


def _thrust_force_ned(msg, max_thrust_n: float) -> np.ndarray:
    """The rotors' force in NED from a SET_ATTITUDE_TARGET: along body -z (FRD)."""
    w, x, y, z = msg.q
    rot = Rotation.from_quat([x, y, z, w])          # scipy is scalar-last
    return rot.apply([0.0, 0.0, -1.0]) * msg.thrust * max_thrust_n


def test_mission_commands_go_out_in_order_up_to_the_flow_hover(rig):
    _to_hover(rig)
    sent = rig.vehicle_side.received
    cmds = [(m.command, m.param1, m.param2) for m in sent if m.get_type() == "COMMAND_LONG"]
    alt_hold = (176.0, 1.0, 2.0)   # MAV_CMD_DO_SET_MODE, custom mode enabled, ALT_HOLD
    arm = (400, 1.0, 0.0)
    guided = (176, 1.0, 20.0)
    assert cmds[0] == alt_hold and arm in cmds and guided in cmds
    assert cmds.index(arm) < cmds.index(guided)       # never GUIDED before armed
    overrides = [m.chan3_raw for m in sent if m.get_type() == "RC_CHANNELS_OVERRIDE"]
    assert overrides[0] == 1100 and 1700 in overrides  # low to arm, then the take-off climb
    assert rig.vehicle_side.mode == "GUIDED_NOGPS" and rig.vehicle_side.armed
    # Every step with a frame ran the pipeline once telemetry was synced, on the vehicle clock.
    t_frames = [t for t, _ in rig.flow.calls]
    assert np.allclose(np.diff(t_frames), FRAME_S)


def test_hover_setpoint_carries_the_weight_and_leans_against_the_flow(rig):
    _to_hover(rig)
    m, t_max = rig.vehicle.mass_kg, rig.vehicle.max_collective_thrust_n
    rig.flow.w = np.zeros(3)
    rig.step(3)
    level = _thrust_force_ned(_setpoints(rig)[-1], t_max)
    # Zero flow: the force is straight up and equals the weight (the climb's integral is small).
    assert level[2] == pytest.approx(-m * GRAVITY_M_S2, rel=0.03)
    assert math.hypot(level[0], level[1]) < 0.05 * m * GRAVITY_M_S2
    rig.flow.w = np.array([0.3, 0.0, 0.0])      # drifting north over the ground
    rig.step()
    sp = _setpoints(rig)[-1]
    f = _thrust_force_ned(sp, t_max)
    assert f[0] < level[0] - 0.02 * m * GRAVITY_M_S2     # leans south: it decelerates the drift
    assert abs(f[1] - level[1]) < 0.01 * m * GRAVITY_M_S2  # and not sideways
    assert f[2] == pytest.approx(-m * GRAVITY_M_S2, rel=0.03)   # still holding its weight
    tilt = math.degrees(math.acos(-f[2] / np.linalg.norm(f)))
    assert 1.0 < tilt <= 20.0 + 1e-6                      # within the loop's tilt limit
    # The setpoint answers this frame: its time_boot_ms is the frame's vehicle capture time.
    t_frame = rig.clock() + ScriptedVehicle.OFFSET_S - 0.01
    assert abs(sp.time_boot_ms - t_frame * 1e3) <= 1


def test_one_bad_frame_is_ridden_out_a_run_of_them_holds_on_the_sonar(rig):
    _to_hover(rig)
    rig.flow.w = np.array([0.1, -0.1, 0.0])
    rig.step(2)
    good = _setpoints(rig)[-1]
    n_sp = len(_setpoints(rig))
    rig.flow.valid = False
    rig.step()
    assert rig.loop.state.phase == Phase.HOVER                 # one bad frame changes nothing
    # It is bridged: a fresh setpoint for this frame from the last flow carried over
    # (control.bridge), still leaning against the drift and holding the weight.
    bridged = _setpoints(rig)[-1]
    assert len(_setpoints(rig)) == n_sp + 1
    t_max = rig.loop.ctx.vehicle.max_collective_thrust_n
    m = rig.loop.ctx.vehicle.mass_kg
    f_good, f_bridged = _thrust_force_ned(good, t_max), _thrust_force_ned(bridged, t_max)
    assert np.all(np.sign(f_bridged[:2]) == np.sign(f_good[:2]))
    assert f_bridged[2] == pytest.approx(-m * GRAVITY_M_S2, rel=0.03)
    t_frame = rig.clock() + ScriptedVehicle.OFFSET_S - 0.01
    assert abs(bridged.time_boot_ms - t_frame * 1e3) <= 1
    rig.step(4)                                                # 0.2 s invalid (> 0.12 s)
    assert rig.loop.state.phase == Phase.HOLD
    assert rig.vehicle_side.mode == "ALT_HOLD"
    assert rig.vehicle_side.last("RC_CHANNELS_OVERRIDE").chan3_raw == 1500   # centred: hold
    rig.flow.valid = True
    rig.step(rig.loop.params.resume_valid_frames + 1)        # the mode goes out, then shows
    assert rig.loop.state.phase == Phase.HOVER and rig.vehicle_side.mode == "GUIDED_NOGPS"


def test_a_failsafe_mode_change_stops_the_flow_law(rig):
    """The vehicle's own ALT_HOLD (as its setpoint-timeout failsafe does) while hovering on
    flow: the loop stops sending attitude setpoints, centres the throttle, and does not
    switch the vehicle back to GUIDED_NOGPS."""
    _to_hover(rig)
    rig.step(3)
    rig.vehicle_side.mode = "ALT_HOLD"
    n_sp = len(_setpoints(rig))
    rig.step(30)
    assert rig.loop.state.phase == Phase.HOLD
    assert len(_setpoints(rig)) == n_sp           # seen on the next heartbeat: no setpoint after
    assert rig.vehicle_side.mode == "ALT_HOLD"    # never fought
    assert rig.vehicle_side.last("RC_CHANNELS_OVERRIDE").chan3_raw == 1500


def test_operator_commands_reach_the_mission(rig):
    _to_hover(rig)
    rig.loop.request("land")
    rig.step()
    assert rig.loop.state.phase == Phase.LAND
    with pytest.raises(ValueError, match="'jump'.*hold, land, abort, disarm"):
        rig.loop.request("jump")
    rig.loop.request("abort")
    rig.step()
    assert rig.loop.state.phase == Phase.ABORT and rig.vehicle_side.mode == "LAND"


def _guided_sends(rig, frames: int):
    """(host time, DO_SET_MODE GUIDED_NOGPS received so far) after each of ``frames`` frames."""
    out = []
    for _ in range(frames):
        rig.step()
        out.append((rig.clock.t, sum(1 for m in rig.vehicle_side.received if m.get_type() ==
                                     "COMMAND_LONG" and m.command == 176 and m.param2 == 20.0)))
    return out


def test_a_lost_mode_command_goes_out_again_once_its_ack_is_overdue(rig):
    """The flow law's setpoints are ignored until the vehicle is in GUIDED_NOGPS, so a lost
    DO_SET_MODE costs until its resend: 0.2 s (its ack overdue), not the 0.5 s of waiting
    for the heartbeat.  Answered, it goes out no more."""
    from groundstation.flight.act import MODE_ACK_WAIT_S
    rig.vehicle_side.ack_commands = True
    _until(rig, Phase.TAKEOFF)
    rig.vehicle_side.lose_mode_commands = 1        # CLIMB's GUIDED_NOGPS is lost
    rig.vehicle_side.sonar_m = 0.5
    sends = _guided_sends(rig, 25)
    times = [t for (t, n), (_, prev) in zip(sends, [(None, 0)] + sends[:-1]) if n > prev]
    assert rig.vehicle_side.mode == "GUIDED_NOGPS"
    assert len(times) == 2 and sends[-1][1] == 2
    assert MODE_ACK_WAIT_S <= times[1] - times[0] <= MODE_ACK_WAIT_S + FRAME_S + 1e-9


def test_an_answered_mode_command_is_not_repeated(rig):
    rig.vehicle_side.ack_commands = True
    _until(rig, Phase.TAKEOFF)
    rig.vehicle_side.sonar_m = 0.5
    sends = _guided_sends(rig, 25)
    assert rig.vehicle_side.mode == "GUIDED_NOGPS" and sends[-1][1] == 1
