"""Software in the loop: the world and the firmware, composed in one place.

Each tick: the world advances 10 ms under the ESC pulses the firmware wrote
last tick and returns what the pins read; the firmware turns that into new
pulses.  The clock decides whether ticks are paced to the wall clock
(:class:`flightmath.clock.RealTimeClock`) or run back to back
(:class:`flightmath.clock.LockstepClock`); nothing else reads time.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from flightmath.clock import LockstepClock, RealTimeClock
from flightmath.quaternion import to_euler
from flightmath.vehicle import GRAVITY_M_S2, Vehicle

from .firmware.config import MODE_NAMES, FirmwareParams
from .firmware.loop import Firmware
from .world.sensors.config import SensorsConfig
from .world.world import World, WorldParams


@dataclass(frozen=True)
class PilotInput:
    """What the person at the transmitter does: normalised sticks and the mode switch.

    Stick directions as the transmitter's: roll right positive, pitch stick
    forward positive (nose down, Mode 2), throttle 0..1, yaw right positive.
    """
    roll: float = 0.0
    pitch: float = 0.0
    throttle: float = 0.0
    yaw: float = 0.0
    mode_switch: float = -1.0  # -1, 0, +1: the three positions of channel 5

    def sticks(self) -> tuple[float, ...]:
        return (self.roll, self.pitch, self.throttle, self.yaw, self.mode_switch)


@dataclass(frozen=True)
class Segment:
    """Hold ``pilot`` from the previous segment's end until ``until_s``.

    With ``hold_position`` the pilot also steers roll and pitch to keep the
    vehicle over its take-off point, as a person watching it would (a human
    in the loop may look at the true position; no controller may).
    """
    until_s: float
    pilot: PilotInput
    label: str = ""
    hold_position: bool = False


def position_holding_pilot(base: PilotInput, truth, home_ned_m, max_stick: float = 0.25,
                           max_tilt_deg: float = 20.0) -> PilotInput:
    """Sticks of a pilot nudging the vehicle back over ``home_ned_m``.

    A PD law on the true horizontal position, turned into the vehicle's
    heading frame: pitch nose-down accelerates forward, roll right goes right.
    """
    p, v = truth.position_ned_m[-1], truth.velocity_ned_m_s[-1]
    yaw = to_euler(truth.q[-1])[2]
    a_n = -0.5 * (p[0] - home_ned_m[0]) - 0.8 * v[0]
    a_e = -0.5 * (p[1] - home_ned_m[1]) - 0.8 * v[1]
    c, s = math.cos(yaw), math.sin(yaw)
    a_fwd, a_right = c * a_n + s * a_e, -s * a_n + c * a_e
    per_stick = math.radians(max_tilt_deg) * GRAVITY_M_S2   # m/s^2 for a full stick (small angles)
    clip = lambda x: max(-max_stick, min(max_stick, x))  # noqa: E731
    return PilotInput(roll=clip(a_right / per_stick), pitch=clip(a_fwd / per_stick),
                      throttle=base.throttle, yaw=base.yaw, mode_switch=base.mode_switch)


@dataclass
class TickRecord:
    t_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    euler_true_rad: np.ndarray
    euler_est_rad: np.ndarray
    height_above_surface_m: float
    height_est_m: float
    armed: bool
    mode: int
    pwm_us: tuple
    label: str


@dataclass
class RunResult:
    records: list[TickRecord] = field(default_factory=list)
    messages: list[str] = field(default_factory=list)
    wall_time_s: float = 0.0
    overruns: int = 0


class Sitl:
    def __init__(self, vehicle: Vehicle, firmware: FirmwareParams, world: WorldParams,
                 sensors: SensorsConfig, seed: int = 0, realtime: bool = False):
        self.vehicle = vehicle
        self.tick_s = 1.0 / firmware.loop_rate_hz
        self.world = World(vehicle, world, sensors, seed=seed, tick_s=self.tick_s)
        self.firmware = Firmware(firmware, vehicle)
        self.clock = RealTimeClock(self.tick_s) if realtime else LockstepClock(self.tick_s)
        self.pwm = (vehicle.rotors.pwm_min_us,) * 4
        self.endpoint = None

    def attach_endpoint(self, endpoint) -> None:
        """Give the firmware a MAVLink endpoint on its UART."""
        self.endpoint = endpoint

    def step(self, pilot: PilotInput, uart_rx: bytes = b"") -> bytes:
        """One tick; ``uart_rx`` arrived on the UART since the last tick, the
        return value is what the firmware writes to it this tick."""
        frame = self.world.step(self.pwm, pilot.sticks())
        if self.endpoint is not None:
            self.endpoint.receive(uart_rx)
        self.pwm = self.firmware.tick(frame)
        tx = self.endpoint.transmit() if self.endpoint is not None else b""
        self.clock.wait_tick()
        return tx

    def height_above_surface_m(self) -> float:
        """True height of the landing gear above whatever is below (truth, for logs)."""
        truth = self.world.truth
        return float(truth.range_down_m[-1]) - self.vehicle.airframe.gear_height_m

    def record(self, label: str) -> TickRecord:
        truth, st = self.world.truth, self.firmware.status
        return TickRecord(self.world.t_s, truth.position_ned_m[-1].copy(),
                          truth.velocity_ned_m_s[-1].copy(), to_euler(truth.q[-1]), to_euler(st.q),
                          self.height_above_surface_m(), st.height_m, st.armed, st.mode,
                          st.pwm_us, label)

    def run(self, script: list[Segment], every: int = 1) -> RunResult:
        result = RunResult()
        start = time.perf_counter()
        k = 0
        home = self.world.x[0:3].copy()
        for seg in script:
            while self.world.t_s < seg.until_s - 1e-9:
                pilot = seg.pilot
                if seg.hold_position and self.world.truth is not None:
                    pilot = position_holding_pilot(pilot, self.world.truth, home)
                self.step(pilot)
                if k % every == 0:
                    result.records.append(self.record(seg.label))
                k += 1
        result.wall_time_s = time.perf_counter() - start
        result.messages = list(self.firmware.status.messages)
        result.overruns = self.clock.overruns
        return result


def demo_script(hover_s: float = 10.0) -> list[Segment]:
    """Arm on the sticks, take off in ALT_HOLD to about 1 m, hover, LAND."""
    idle = PilotInput(throttle=0.0, mode_switch=0.0)
    return [
        Segment(2.0, idle, "wait"),                                   # observer settles
        Segment(3.2, PilotInput(throttle=0.0, yaw=1.0, mode_switch=0.0), "arm"),  # 1 s hold
        Segment(4.0, PilotInput(throttle=0.5, mode_switch=0.0), "spool"),
        Segment(6.2, PilotInput(throttle=0.8, mode_switch=0.0), "climb", True),  # 0.5 m/s
        Segment(6.2 + hover_s, PilotInput(throttle=0.5, mode_switch=0.0), "hover", True),
        Segment(6.2 + hover_s + 8.0, PilotInput(throttle=0.5, mode_switch=1.0), "land", True),
    ]


def summarise(result: RunResult) -> dict:
    recs = result.records
    hover = [r for r in recs if r.label == "hover"]
    land = [r for r in recs if r.label == "land"]
    tilt = lambda r: math.degrees(math.acos(math.cos(r.euler_true_rad[0]) * math.cos(r.euler_true_rad[1])))  # noqa: E731
    h = np.array([r.height_above_surface_m for r in hover]) if hover else np.zeros(1)
    touchdown_speed = float("nan")
    for prev, cur in zip(land, land[1:]):
        if cur.height_above_surface_m <= 0.005 < prev.height_above_surface_m:
            touchdown_speed = float(prev.velocity_ned_m_s[2])
            break
    sim_time = recs[-1].t_s if recs else 0.0
    return {
        "sim_time_s": round(sim_time, 3),
        "wall_time_s": round(result.wall_time_s, 3),
        "realtime_factor": round(sim_time / result.wall_time_s, 1) if result.wall_time_s else None,
        "hover_height_mean_m": round(float(h.mean()), 4),
        "hover_height_std_m": round(float(h.std()), 4),
        "hover_max_tilt_deg": round(max((tilt(r) for r in hover), default=0.0), 3),
        "hover_drift_m": round(float(np.linalg.norm(hover[-1].position_ned_m[:2]
                                                    - hover[0].position_ned_m[:2])), 4) if hover else None,
        "touchdown_speed_m_s": round(touchdown_speed, 4),
        "disarmed_at_end": not recs[-1].armed if recs else False,
        "final_mode": MODE_NAMES.get(recs[-1].mode, str(recs[-1].mode)) if recs else None,
        "deadline_misses": result.overruns,
        "messages": result.messages,
    }
