"""The world around the APM: physics, platform, sensors and the RC transmitter.

One call, :meth:`World.step`, advances one firmware tick: the ESC commands
held over the tick drive ``tick_s / step_s`` RK4 steps of the rigid-body model
(one numba kernel), the truth at each step feeds the sensor models, and the
result is the :class:`firmware_sim.hal.SensorFrame` the firmware reads next.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightmath.params import spec
from flightmath.quaternion import from_euler
from flightmath.vehicle import Vehicle, omega_from_pwm
from firmware_sim import hal

from .dynamics import PhysicsParams, initial_state, param_vector, simulate_tick
from .platform import Platform, PlatformParams
from .sensors import Imu, Magnetometer, RcReceiver, Sonar
from .sensors.config import SensorsConfig
from .truth import TruthBlock


@dataclass(frozen=True)
class InitialPose:
    position_ned_m: tuple[float, ...] = spec((0.0, 0.0, 0.0), length=3, ge=-1e4, le=1e4, unit="m",
                                             doc="z = 0 is the floor")
    euler_deg: tuple[float, ...] = spec((0.0, 0.0, 0.0), length=3, ge=-180.0, le=180.0,
                                        unit="deg", doc="roll, pitch, yaw")
    on_ground: bool = spec(True, doc="place the gear on the surface below, ignoring position z")


@dataclass(frozen=True)
class WorldParams:
    physics: PhysicsParams = PhysicsParams()
    platform: PlatformParams = PlatformParams()
    initial: InitialPose = InitialPose()
    mag_field_ned_gauss: tuple[float, ...] = spec((0.15550, -0.01036, 0.54601), length=3,
                                                  ge=-2.0, le=2.0, unit="G",
                                                  doc="the Earth's field where it flies (thesis 3.2.2)")


def range_down(position, q_rows, plat_rows) -> np.ndarray:
    """Distance along body +z from each position to the platform top or floor."""
    x, y, z = q_rows[:, 1], q_rows[:, 2], q_rows[:, 3]
    w = q_rows[:, 0]
    d = np.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], axis=1)
    dz = np.maximum(d[:, 2], 1e-3)
    t_floor = -position[:, 2] / dz
    t_plat = (plat_rows[:, 0] - position[:, 2]) / dz
    hit = position + t_plat[:, None] * d
    inside = ((np.abs(hit[:, 0] - plat_rows[:, 2]) <= plat_rows[:, 6])
              & (np.abs(hit[:, 1] - plat_rows[:, 3]) <= plat_rows[:, 6]) & (t_plat > 0))
    out = np.where(inside, t_plat, t_floor)
    return np.where(d[:, 2] > 0.05, np.maximum(out, 0.0), 1e3)  # looking sideways: no echo


class World:
    def __init__(self, vehicle: Vehicle, params: WorldParams, sensors: SensorsConfig,
                 seed: int = 0, tick_s: float = 0.01):
        self.vehicle, self.params, self.tick_s = vehicle, params, tick_s
        self.n_steps = int(round(tick_s / params.physics.step_s))
        if abs(self.n_steps * params.physics.step_s - tick_s) > 1e-12:
            raise ValueError(f"physics step {params.physics.step_s} s must divide the tick {tick_s} s")
        self.h = tick_s / self.n_steps
        self._prm = param_vector(vehicle, params.physics)
        self.platform = Platform(params.platform)
        streams = np.random.SeedSequence(seed).spawn(4)
        gens = [np.random.default_rng(s) for s in streams]
        self.imu = Imu(sensors.imu, gens[0])
        self.mag = Magnetometer(sensors.mag, gens[1], np.asarray(params.mag_field_ned_gauss))
        self.sonar = Sonar(sensors.sonar, gens[2])
        self.rc = RcReceiver(sensors.rc, gens[3])
        self.tick = 0
        self.x = self._initial_state(params.initial)
        self._states = np.empty((self.n_steps, len(self.x)))
        self._accel = np.empty((self.n_steps, 3))
        self._offsets = np.arange(2 * self.n_steps + 1) * (0.5 * self.h)
        self.truth: TruthBlock | None = None

    def _initial_state(self, init: InitialPose) -> np.ndarray:
        q = from_euler(*np.radians(init.euler_deg))
        pos = np.array(init.position_ned_m, dtype=float)
        if init.on_ground:
            # Rest the feet on the surface below, pre-compressed by the static
            # load so the run starts in equilibrium.
            row = self.platform.rows(np.array([0.0]))[0]
            over = abs(pos[0] - row[2]) <= row[6] and abs(pos[1] - row[3]) <= row[6]
            surface_z = row[0] if over else 0.0
            sag = self.vehicle.mass_kg * 9.81 / (4 * self.params.physics.contact.stiffness_n_m)
            pos[2] = surface_z - self.vehicle.airframe.gear_height_m + sag
        return initial_state(pos, q)

    @property
    def t_s(self) -> float:
        return self.tick * self.tick_s

    def step(self, pwm_us, sticks=(0.0, 0.0, 0.0, 0.0, 0.0)) -> hal.SensorFrame:
        """Advance one tick with the ESCs at ``pwm_us``; return what the pins read."""
        t0 = self.t_s
        w_cmd = omega_from_pwm(pwm_us, self.vehicle.rotors)  # (4.15)
        plat = self.platform.rows(t0 + self._offsets)
        self.x = simulate_tick(self.x, w_cmd, self._prm, plat, self.n_steps, self.h,
                               self._states, self._accel)
        self.tick += 1
        st = self._states
        q = st[:, 6:10]
        end_rows = plat[2::2]
        # Specific force a_B = R^T (a - g e3): what an ideal accelerometer reads.
        f_ned = self._accel.copy()
        f_ned[:, 2] -= self._prm[1]
        f_body = np.einsum("nji,nj->ni", _rot_rows(q), f_ned)
        times = t0 + np.arange(1, self.n_steps + 1) * self.h
        self.truth = TruthBlock(times, st[:, 0:3].copy(), st[:, 3:6].copy(), q.copy(),
                                st[:, 10:13].copy(), f_body, st[:, 13:17].copy(),
                                range_down(st[:, 0:3], q, end_rows))
        t_us = int(round(self.t_s * 1e6))
        return hal.SensorFrame(t_us=t_us, imu=self.imu.sample(self.truth),
                               mag=self.mag.sample(self.truth), sonar=self.sonar.sample(self.truth),
                               rc=self.rc.frame(t_us, sticks))

    def platform_height_m(self) -> float:
        return float(self.platform.height_m(self.t_s))


def _rot_rows(q: np.ndarray) -> np.ndarray:
    """Rotation matrices of many quaternions at once, shape (N, 3, 3)."""
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)
