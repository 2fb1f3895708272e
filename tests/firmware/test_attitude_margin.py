"""The roll/pitch loop of (4.10) keeps a stated stability margin over the vehicles a sweep flies.

Two independent views of one loop:

* a linear discrete-time model written here from the parameters alone: the rigid body
  ``1/(J s^2)`` behind the rotors' first-order lag, the torque law ``Gamma s + alpha/2``
  (``q~ = theta/2`` for small angles), the gyro's 2nd-order Butterworth DLPF and the mean
  of the tick's two 200 Hz samples (a 2.5 ms delay), held for the 10 ms tick (ZOH).  Its
  gain margin is how much lighter the airframe may be before the loop is unstable;
* the emulator: world (rigid body, rotors, MPU6000) and firmware (observer, (4.10), mixer)
  in ALT_HOLD, bisected on the inertia scale for the onset of the limit cycle (the roll
  pair's PWM difference swinging between the motor limits instead of ~1 us of noise).

They agree within 10 % at the nominal rotors (the linear model is the more pessimistic);
the thesis's flight gains (4.11) have a gain margin of 1.2-1.3 on the assumed inertia (a
20 % lighter vehicle, in the robustness sweep's range, climbs away limit-cycling), the
defaults 2.5 (8 dB) at the nominal vehicle and >= 1.5 over the sweep's inertia and
rotor-lag ranges.
"""
import dataclasses

import numpy as np
import pytest
from scipy import signal

from firmware_sim import configs
from firmware_sim.firmware.attitude import THESIS_FLIGHT_GAINS, AttitudeGains
from firmware_sim.sitl import Sitl, demo_script

J_NOMINAL = 0.0135          # kg m^2, roll/pitch (configs/vehicle.toml)
SWEEP_INERTIA = (0.8, 1.25)  # configs/sweeps/robustness.toml
SWEEP_ROTOR_LAG = (0.03, 0.06)
DLPF_HZ, TICK_S, SAMPLE_MEAN_DELAY_S = 42.0, 0.01, 0.0025


def _loop_response(gains, j, tau):
    """Open-loop frequency response of the roll loop, (w rad/s, L(e^jwT))."""
    gamma, alpha = gains.gamma_n_m_s[0], gains.alpha_n_m
    wc = 2.0 * np.pi * DLPF_HZ
    num = np.polymul([gamma, alpha / 2.0], [wc ** 2])
    den = np.polymul(np.polymul([j, 0.0, 0.0], [tau, 1.0]), [1.0, np.sqrt(2.0) * wc, wc ** 2])
    nd, dd, _ = signal.cont2discrete((num, den), TICK_S, method="zoh")
    w = np.linspace(0.05, 0.999 * np.pi / TICK_S, 100_000)
    _, h = signal.freqz(np.squeeze(nd), dd, worN=w * TICK_S)
    return w, h * np.exp(-1j * w * SAMPLE_MEAN_DELAY_S)


def linear_gain_margin(gains, j=J_NOMINAL, tau=0.04):
    w, h = _loop_response(gains, j, tau)
    phase = np.unwrap(np.angle(h))
    cross = np.flatnonzero(np.diff(np.sign(phase + np.pi)))
    return 1.0 / abs(h[cross[0]])


def linear_phase_margin_deg(gains, j=J_NOMINAL, tau=0.04):
    w, h = _loop_response(gains, j, tau)
    k = np.argmin(abs(abs(h) - 1.0))
    return 180.0 + np.degrees(np.unwrap(np.angle(h))[k])


def hover_pwm_swing_us(gains, inertia_scale, tau):
    """Std of the roll pair's PWM difference over 8 s of ALT_HOLD hover (us)."""
    v, fw = configs.load_vehicle(), configs.load_firmware()
    air = dataclasses.replace(v.airframe, inertia_kg_m2=tuple(x * inertia_scale
                                                              for x in v.airframe.inertia_kg_m2))
    v = dataclasses.replace(v, airframe=air,
                            rotors=dataclasses.replace(v.rotors, time_constant_s=tau))
    sitl = Sitl(v, dataclasses.replace(fw, attitude=gains), configs.load_world(),
                configs.load_sensors(), seed=0)
    hover = [r for r in sitl.run(demo_script(8.0)).records if r.label == "hover"]
    pwm = np.array([r.pwm_us for r in hover], float)
    return float(np.std(pwm[:, 1] - pwm[:, 3]))


LIMIT_CYCLE_US = 20.0        # a settled hover swings ~1 us; a limit cycle 300-600 us


def emulator_gain_margin(gains, tau, lo=0.2, hi=1.5, steps=6):
    """1 / (the inertia scale where the limit cycle starts), by bisection."""
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if hover_pwm_swing_us(gains, mid, tau) > LIMIT_CYCLE_US:
            lo = mid
        else:
            hi = mid
    return 2.0 / (lo + hi)


@pytest.mark.parametrize("gains", [THESIS_FLIGHT_GAINS, AttitudeGains()], ids=["thesis", "default"])
def test_emulator_limit_cycle_starts_where_the_linear_model_loses_stability(gains):
    tau = 0.04
    linear, emulated = linear_gain_margin(gains, tau=tau), emulator_gain_margin(gains, tau)
    print(f"gain margin at rotor lag {tau} s: linear {linear:.3f}, emulator {emulated:.3f}")
    assert emulated == pytest.approx(linear, rel=0.10)


def test_thesis_flight_gains_have_no_margin_on_the_assumed_inertia():
    """Why the defaults are not (4.11): a 20 % lighter airframe with slower rotors
    limit-cycles between the motor limits."""
    assert linear_gain_margin(THESIS_FLIGHT_GAINS, tau=0.04) < 1.3
    assert hover_pwm_swing_us(THESIS_FLIGHT_GAINS, 0.8, 0.06) > 100.0


def test_default_gains_keep_a_margin_over_the_sweeps_vehicles():
    gains = AttitudeGains()
    margins = {(s, tau): linear_gain_margin(gains, J_NOMINAL * s, tau)
               for s in SWEEP_INERTIA for tau in SWEEP_ROTOR_LAG}
    print({k: round(v, 2) for k, v in margins.items()},
          f"nominal: GM {linear_gain_margin(gains):.2f}, PM {linear_phase_margin_deg(gains):.1f} deg")
    assert linear_gain_margin(gains) >= 2.0                  # 6 dB at the nominal vehicle
    assert min(margins.values()) >= 1.5
    # The rotors' lag alone costs ~40 deg at the crossover: this law at 100 Hz cannot keep
    # the usual 45 deg and its rate damping (docs/architecture.md).
    assert linear_phase_margin_deg(gains) >= 15.0
    # The emulator at the sweep's corners, and well past its lightest airframe.
    for scale, tau in [(0.8, 0.06), (0.5, 0.04), (1.25, 0.03), (2.0, 0.06)]:
        assert hover_pwm_swing_us(gains, scale, tau) < 5.0, (scale, tau)


def test_default_gains_settle_faster_than_the_flight_gains():
    """The attitude's slowest closed-loop pole (J s^2 + Gamma s + alpha/2, its real part):
    what the flow loops on the ground see as the attitude lag."""
    slow = lambda g: min(abs(np.roots([J_NOMINAL, g.gamma_n_m_s[0], g.alpha_n_m / 2.0]).real))
    assert slow(THESIS_FLIGHT_GAINS) == pytest.approx(2.75, abs=0.05)
    assert slow(AttitudeGains()) == pytest.approx(0.3 / (2 * J_NOMINAL), rel=1e-9)   # complex pair
    assert slow(AttitudeGains()) > 10.0
