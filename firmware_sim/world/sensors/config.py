"""Parameter schema of the simulated APM 2.5 sensor chips (``configs/sensors.toml``).

SI units throughout (rad, m, s, gauss for the magnetic field, us for PWM);
datasheet figures in other units are converted in the TOML comments.  Load
with ``flightmath.params.load(path, SensorsConfig)``.
"""
from __future__ import annotations

from dataclasses import dataclass

from firmware_sim.hal import RC_CHANNELS
from flightmath.params import ConfigError, spec


@dataclass(frozen=True)
class ImuConfig:
    """MPU6000 gyro + accelerometer, its DLPF and the rotor vibration reaching it."""
    internal_rate_hz: float = spec(1000.0, gt=0.0, le=8000.0, unit="Hz",
                                   doc="ADC rate with the DLPF on; must equal the truth-row rate")
    output_divider: int = spec(5, ge=1, le=256,
                               doc="1 + SMPLRT_DIV: output rate = internal_rate_hz / divider")
    dlpf_gyro_hz: float = spec(42.0, gt=0.0, unit="Hz", doc="DLPF_CFG=3 gyro bandwidth")
    dlpf_accel_hz: float = spec(44.0, gt=0.0, unit="Hz", doc="DLPF_CFG=3 accel bandwidth")
    gyro_noise_density_rad_s_rthz: float = spec(8.7266e-5, ge=0.0, le=0.1, unit="rad/s/sqrt(Hz)",
                                                 doc="datasheet 0.005 deg/s/sqrt(Hz)")
    accel_noise_density_m_s2_rthz: float = spec(3.9227e-3, ge=0.0, le=1.0, unit="m/s^2/sqrt(Hz)",
                                                 doc="datasheet 400 ug/sqrt(Hz)")
    gyro_bias_init_std_rad_s: float = spec(0.0, ge=0.0, le=1.0, unit="rad/s",
                                           doc="turn-on bias, drawn once per instance")
    accel_bias_init_std_m_s2: float = spec(0.0, ge=0.0, le=5.0, unit="m/s^2")
    gyro_bias_walk_rad_s_rts: float = spec(0.0, ge=0.0, le=0.1, unit="rad/s/sqrt(s)",
                                           doc="bias random-walk density")
    accel_bias_walk_m_s2_rts: float = spec(0.0, ge=0.0, le=1.0, unit="m/s^2/sqrt(s)")
    mount: str = spec("gel", choices=("foam", "gel"), doc="thesis 5.2.1")
    foam_transmissibility: float = spec(0.8, ge=0.0, le=2.0,
                                        doc="fraction of frame vibration reaching the chip")
    gel_transmissibility: float = spec(0.15, ge=0.0, le=2.0)
    accel_vibration_m_s2_per_rad2_s2: float = spec(0.0, ge=0.0, le=1e-3,
                                                   unit="(m/s^2)/(rad/s)^2",
                                                   doc="once-per-rev amplitude / omega^2")
    accel_blade_pass_ratio: float = spec(0.0, ge=0.0, le=10.0,
                                         doc="2x (blade-pass) z amplitude / 1x amplitude")
    gyro_vibration_rad_s_per_rad2_s2: float = spec(0.0, ge=0.0, le=1e-4,
                                                   unit="(rad/s)/(rad/s)^2")

    @property
    def transmissibility(self) -> float:
        return self.foam_transmissibility if self.mount == "foam" else self.gel_transmissibility

    def __post_init__(self):
        nyquist = 0.5 * self.internal_rate_hz
        for key in ("dlpf_gyro_hz", "dlpf_accel_hz"):
            if getattr(self, key) >= nyquist:
                raise ConfigError("", key, f"must be below the Nyquist rate {nyquist} Hz")


@dataclass(frozen=True)
class MagConfig:
    """HMC5883L with the vehicle's hard/soft iron (thesis 3.1) and motor-current field."""
    rate_hz: float = spec(50.0, gt=0.0, le=160.0, unit="Hz", doc="thesis 3.1.2")
    noise_std_gauss: float = spec(0.002, ge=0.0, le=0.1, unit="G", doc="per axis")
    scale_e: tuple[float, ...] = spec((1.0, 1.0, 1.0), length=3, gt=0.0, le=5.0,
                                      doc="E_k of (3.1)")
    misalignment_rho_rad: tuple[float, ...] = spec((0.0, 0.0, 0.0), length=3, ge=-1.0,
                                                   le=1.0, unit="rad", doc="rho_k of (3.1)")
    offset_xi_gauss: tuple[float, ...] = spec((0.0, 0.0, 0.0), length=3, ge=-2.0, le=2.0,
                                              unit="G", doc="xi_k = b_m of (3.1)")
    current_at_ref_a: float = spec(0.0, ge=0.0, le=500.0, unit="A",
                                   doc="total motor current with all rotors at the ref speed")
    current_ref_omega_rad_s: float = spec(988.0, gt=0.0, unit="rad/s")
    current_field_gauss_per_a: tuple[float, ...] = spec((0.0, 0.0, 0.0), length=3,
                                                        ge=-0.1, le=0.1, unit="G/A",
                                                        doc="body-fixed field per amp")


@dataclass(frozen=True)
class SonarConfig:
    """Maxbotix LV-EZ0 pointing along body +z."""
    period_s: float = spec(0.049, gt=0.0, le=1.0, unit="s", doc="EZ0 reading cycle")
    noise_std_m: float = spec(0.0254, ge=0.0, le=1.0, unit="m")
    beam_half_angle_rad: float = spec(0.0, ge=0.0, lt=1.5, unit="rad",
                                      doc="0 reads along the axis only")


@dataclass(frozen=True)
class RcConfig:
    """PPM receiver: per-channel stick end points as the transmitter sends them."""
    min_us: tuple[int, ...] = spec(length=RC_CHANNELS, ge=800, le=2200, unit="us")
    centre_us: tuple[int, ...] = spec(length=RC_CHANNELS, ge=800, le=2200, unit="us")
    max_us: tuple[int, ...] = spec(length=RC_CHANNELS, ge=800, le=2200, unit="us")
    jitter_us: int = spec(1, ge=0, le=20, unit="us", doc="uniform integer in [-j, j]")

    def __post_init__(self):
        for i, (lo, mid, hi) in enumerate(zip(self.min_us, self.centre_us, self.max_us)):
            if not lo < mid < hi:
                raise ConfigError("", f"centre_us[{i}]",
                                  f"need min_us < centre_us < max_us, got {lo}, {mid}, {hi}")


@dataclass(frozen=True)
class SensorsConfig:
    imu: ImuConfig
    mag: MagConfig
    sonar: SonarConfig
    rc: RcConfig
