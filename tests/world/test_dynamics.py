"""Rigid-body physics against closed forms and conservation laws."""
import dataclasses
import math

import numpy as np
import pytest

from firmware_sim import configs
from firmware_sim.world.dynamics import (ContactParams, PhysicsParams, contact_wrench, initial_state,
                                         param_vector, simulate_tick)
from firmware_sim.world.platform import Platform, PlatformParams
from flightmath import quaternion as Q
from flightmath.vehicle import GRAVITY_M_S2

H = 0.001
N = 10


@pytest.fixture(scope="module")
def vehicle():
    return configs.load_vehicle()


def run(x, w_cmd, prm, seconds, platform=None):
    """Integrate ``seconds`` of flight; returns final state and all 1 kHz states."""
    platform = platform or Platform(PlatformParams(base_height_m=0.0, half_size_m=0.01,
                                                   centre_ned_m=(1e3, 1e3)))
    states, accels, out = [], [], np.empty((N, 17))
    acc = np.empty((N, 3))
    offsets = np.arange(2 * N + 1) * 0.5 * H
    for k in range(int(round(seconds / (N * H)))):
        x = simulate_tick(x, np.asarray(w_cmd, float), prm, platform.rows(k * N * H + offsets),
                          N, H, out, acc)
        states.append(out.copy())
        accels.append(acc.copy())
    return x, np.concatenate(states), np.concatenate(accels)


def test_free_fall_matches_g(vehicle):
    prm = param_vector(vehicle, PhysicsParams(linear_drag_n_s_m=0.0))
    x0 = initial_state(position_ned_m=(0, 0, -100.0), velocity_ned_m_s=(1.0, 0, 0))
    x, _, acc = run(x0, [0, 0, 0, 0], prm, 2.0)
    assert x[5] == pytest.approx(GRAVITY_M_S2 * 2.0, rel=1e-12)
    assert x[2] == pytest.approx(-100.0 + 0.5 * GRAVITY_M_S2 * 4.0, rel=1e-12)
    assert x[0] == pytest.approx(2.0, rel=1e-12)
    np.testing.assert_allclose(acc[-1], [0, 0, GRAVITY_M_S2], atol=1e-12)


def test_hover_thrust_equals_weight_at_the_speed_b_predicts(vehicle):
    w_h = math.sqrt(vehicle.mass_kg * GRAVITY_M_S2 / (4 * vehicle.rotors.thrust_coeff))  # (4.17)
    assert 4 * vehicle.rotors.thrust_coeff * w_h ** 2 == pytest.approx(vehicle.mass_kg * GRAVITY_M_S2)
    prm = param_vector(vehicle, PhysicsParams())
    x0 = initial_state(position_ned_m=(0, 0, -5.0), rotor_omega_rad_s=[w_h] * 4)
    x, states, _ = run(x0, [w_h] * 4, prm, 3.0)
    np.testing.assert_allclose(x[0:6], [0, 0, -5.0, 0, 0, 0], atol=1e-9)
    np.testing.assert_allclose(x[10:13], 0, atol=1e-12)


def test_motor_first_order_response(vehicle):
    prm = param_vector(vehicle, PhysicsParams())
    tau = vehicle.rotors.time_constant_s
    x0 = initial_state(position_ned_m=(0, 0, -100.0))
    _, states, _ = run(x0, [500.0] * 4, prm, 0.2)
    t = (np.arange(len(states)) + 1) * H
    np.testing.assert_allclose(states[:, 13], 500.0 * (1 - np.exp(-t / tau)), rtol=1e-6)


def test_torque_free_spin_conserves_angular_momentum_and_energy(vehicle):
    asym = dataclasses.replace(vehicle, airframe=dataclasses.replace(
        vehicle.airframe, inertia_kg_m2=(0.011, 0.017, 0.029)))
    prm = param_vector(asym, PhysicsParams(linear_drag_n_s_m=0.0))
    inertia = np.diag(asym.airframe.inertia_kg_m2)
    x0 = initial_state(position_ned_m=(0, 0, -1e4), q=Q.from_euler(0.3, -0.5, 1.0),
                       omega_body_rad_s=(2.0, 0.3, -4.0))
    _, states, _ = run(x0, [0, 0, 0, 0], prm, 5.0)

    def momentum(s):
        return Q.to_matrix(s[6:10]) @ inertia @ s[10:13]

    L0 = momentum(x0)
    E0 = 0.5 * x0[10:13] @ inertia @ x0[10:13]
    for s in states[::100]:
        np.testing.assert_allclose(momentum(s), L0, rtol=0, atol=1e-9 * np.linalg.norm(L0) * 1e3)
        assert 0.5 * s[10:13] @ inertia @ s[10:13] == pytest.approx(E0, rel=1e-8)
    # The body rate really changed direction: this was not a trivial test.
    assert np.linalg.norm(states[-1, 10:13] - x0[10:13]) > 0.1


def test_gyroscopic_torque_balances_angular_momentum(vehicle):
    """d/dt [R (I Omega + h)] = R tau, with h the rotors' momentum (2.26).

    Rotors 1, 3 faster than 2, 4 at constant speed: a net rotor momentum and a
    yaw torque, no roll/pitch torque.  Balance is checked by integrating
    R(t) tau(t) with Simpson's rule over the 1 kHz states.
    """
    prm = param_vector(vehicle, PhysicsParams(linear_drag_n_s_m=0.0))
    inertia = vehicle.inertia
    a, c = 700.0, 400.0
    x0 = initial_state(position_ned_m=(0, 0, -1e4), q=Q.from_euler(0.2, 0.1, 0.0),
                       omega_body_rad_s=(1.5, -1.0, 0.5), rotor_omega_rad_s=(a, c, a, c))
    _, states, _ = run(x0, (a, c, a, c), prm, 1.0)
    states = np.vstack([x0, states])
    ir = vehicle.rotors.rotor_inertia_kg_m2
    hz = ir * (-a + c - a + c)
    tau_z = vehicle.rotors.torque_coeff * 2 * (a * a - c * c)

    def momentum(s):
        return Q.to_matrix(s[6:10]) @ (inertia @ s[10:13] + np.array([0, 0, hz]))

    world_torque = np.array([Q.to_matrix(s[6:10]) @ np.array([0, 0, tau_z]) for s in states])
    from scipy.integrate import simpson
    impulse = simpson(world_torque, dx=H, axis=0)
    np.testing.assert_allclose(momentum(states[-1]) - momentum(states[0]), impulse, atol=1e-7)
    # Without the gyroscopic term the body rates would differ visibly.
    assert abs(hz) > 1e-3


def total_energy(states, vehicle, k):
    """Kinetic + rotational + gravity (height = -z) + spring energy of the feet on the floor."""
    m, a = vehicle.mass_kg, vehicle.airframe
    w, gh = a.gear_half_width_m, a.gear_height_m
    feet = np.array([[w, w, gh], [w, -w, gh], [-w, w, gh], [-w, -w, gh]])
    e = (0.5 * m * np.sum(states[:, 3:6] ** 2, axis=1) + m * GRAVITY_M_S2 * -states[:, 2]
         + 0.5 * np.einsum("ni,ij,nj->n", states[:, 10:13], vehicle.inertia, states[:, 10:13]))
    for s_i, st in enumerate(states):
        depth = st[2] + (Q.to_matrix(st[6:10]) @ feet.T)[2]
        e[s_i] += 0.5 * k * np.sum(np.maximum(depth, 0.0) ** 2)
    return e


def test_drop_onto_floor_no_sinking_no_energy_gain(vehicle):
    physics = PhysicsParams(linear_drag_n_s_m=0.0)
    prm = param_vector(vehicle, physics)
    m, k = vehicle.mass_kg, physics.contact.stiffness_n_m
    gear = vehicle.airframe.gear_height_m
    x0 = initial_state(position_ned_m=(0, 0, -gear - 0.5), q=Q.from_euler(0.05, -0.03, 0.0))
    _, states, _ = run(x0, [0, 0, 0, 0], prm, 3.0)
    e = total_energy(np.vstack([x0, states]), vehicle, k)
    assert np.all(np.diff(e) <= 1e-9 * abs(e[0]) + 1e-9)   # contact only ever removes energy
    assert e[-1] < e[0] - 0.5 * m * GRAVITY_M_S2 * 0.5 * 0.5  # and the impact did dissipate
    depth = states[:, 2] + gear
    assert depth.max() < 0.05                               # no sinking through
    np.testing.assert_allclose(states[-1, 3:6], 0, atol=1e-3)
    assert states[-1, 2] == pytest.approx(-gear + m * GRAVITY_M_S2 / (4 * k), abs=5e-4)


def test_friction_stops_sliding_within_coulomb_distance(vehicle):
    physics = PhysicsParams(linear_drag_n_s_m=0.0)
    prm = param_vector(vehicle, physics)
    gear = vehicle.airframe.gear_height_m
    sag = vehicle.mass_kg * GRAVITY_M_S2 / (4 * physics.contact.stiffness_n_m)
    v0, mu = 1.0, physics.contact.friction_coeff
    x0 = initial_state(position_ned_m=(0, 0, -gear + sag), velocity_ned_m_s=(v0, 0, 0))
    _, states, _ = run(x0, [0, 0, 0, 0], prm, 1.5)
    e = total_energy(np.vstack([x0, states]), vehicle, physics.contact.stiffness_n_m)
    assert np.all(np.diff(e) <= 1e-9)                # sliding never gains energy
    speed = np.linalg.norm(states[:, 3:5], axis=1)
    assert speed[-1] < 1e-3                          # and it stops
    coulomb = v0 ** 2 / (2 * mu * GRAVITY_M_S2)      # distance for pure Coulomb friction
    assert states[-1, 0] == pytest.approx(coulomb, rel=0.1)


def test_rests_on_heaving_platform_and_contact_is_detectable(vehicle):
    plat = Platform(PlatformParams(motion="sine", base_height_m=0.3, amplitude_m=0.1,
                                   frequency_hz=0.3))
    physics = PhysicsParams()
    prm = param_vector(vehicle, physics)
    gear = vehicle.airframe.gear_height_m
    x0 = initial_state(position_ned_m=(0, 0, -0.3 - gear))
    _, states, _ = run(x0, [0, 0, 0, 0], prm, 4.0, platform=plat)
    t = (np.arange(len(states)) + 1) * H
    deck_z = -plat.height_m(t)
    gap = deck_z - (states[:, 2] + gear)   # > 0: feet above the deck
    assert gap.min() > -0.01               # never sinks more than a centimetre
    assert gap.max() < 0.005               # a 0.3 Hz, 0.1 m heave never throws it off
    force, _ = contact_wrench(states[-1], prm, plat.rows(np.array([t[-1]]))[0])
    assert -force[2] == pytest.approx(vehicle.mass_kg * (GRAVITY_M_S2 + plat.climb_rate_m_s(t[-1]) * 0
                                                         ), rel=0.3)
    airborne = initial_state(position_ned_m=(0, 0, -3.0))
    force, _ = contact_wrench(airborne, prm, plat.rows(np.array([0.0]))[0])
    assert np.all(force == 0.0)


def test_off_platform_feet_land_on_the_floor(vehicle):
    plat = Platform(PlatformParams(base_height_m=0.3, half_size_m=0.6, centre_ned_m=(0.0, 0.0)))
    prm = param_vector(vehicle, PhysicsParams(contact=ContactParams()))
    gear = vehicle.airframe.gear_height_m
    x0 = initial_state(position_ned_m=(3.0, 0, -gear - 0.2))
    x, _, _ = run(x0, [0, 0, 0, 0], prm, 1.5, platform=plat)
    assert x[2] + gear == pytest.approx(0.0, abs=2e-3)   # floor, not deck height


def test_feet_meet_the_deck_side_not_its_top(vehicle):
    """Sliding on the floor into the deck's side: the side stops it; nothing
    may launch it up through the top (a foot inside the block is pushed out
    through the nearest face, here the side 1-2 cm away, not the top 30 cm up)."""
    plat = Platform(PlatformParams(base_height_m=0.3, half_size_m=0.6, centre_ned_m=(0.0, 0.0)))
    physics = PhysicsParams(linear_drag_n_s_m=0.0)
    prm = param_vector(vehicle, physics)
    gear, half_w = vehicle.airframe.gear_height_m, vehicle.airframe.gear_half_width_m
    sag = vehicle.mass_kg * GRAVITY_M_S2 / (4 * physics.contact.stiffness_n_m)
    x_start = 0.6 + half_w + 0.02                        # rear feet 2 cm outside the side
    x0 = initial_state(position_ned_m=(x_start, 0, -gear + sag), velocity_ned_m_s=(-0.5, 0, 0))
    _, states, _ = run(x0, [0, 0, 0, 0], prm, 1.0, platform=plat)
    ke = 0.5 * vehicle.mass_kg * np.sum(states[:, 3:6] ** 2, axis=1)
    assert ke.max() <= 0.5 * vehicle.mass_kg * 0.5 ** 2 * (1 + 1e-6)   # no energy from the deck
    assert states[:, 2].min() > -gear - 0.02         # never thrown up (the deck top is 0.3 m)
    rear_feet_x = states[:, 0] - half_w
    assert rear_feet_x.min() > 0.6 - 0.03             # stopped at the side, not through it


@pytest.mark.parametrize("motion", ["static", "sine", "sum_of_sines", "horizontal"])
def test_platform_rows_agree_with_its_motion(motion):
    """The kernel rows are the height, velocity and centre the platform reports,
    and the climb rate is the time derivative of the height (central difference)."""
    plat = Platform(PlatformParams(motion=motion, base_height_m=0.5, seed=3))
    t = np.linspace(0.0, 7.0, 41)
    rows = plat.rows(t)
    np.testing.assert_allclose(-rows[:, 0], plat.height_m(t), atol=1e-12)
    np.testing.assert_allclose(rows[:, 2:4], plat.centre_ned_m(t), atol=1e-12)
    vel = plat.velocity_ned_m_s(t)
    np.testing.assert_allclose(rows[:, [4, 5, 1]], vel, atol=1e-12)
    h = 1e-5
    fd = (plat.height_m(t + h) - plat.height_m(t - h)) / (2 * h)
    np.testing.assert_allclose(plat.climb_rate_m_s(t), fd, atol=1e-8)
    np.testing.assert_allclose(rows[:, 6], 0.6)
