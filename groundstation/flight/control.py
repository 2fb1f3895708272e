"""Control: the mission's commands and the percept -> setpoints and link actions.

Pure: ``control(state, phase, commands, percept, ctx) -> (state, Control)``,
as :func:`groundstation.mission.step` is.  It turns the mission's commands
into :class:`Action` records for the act stage, keeps which flow law is
flying, and in a flow phase with valid flow runs the climb, hover (4.29) or
landing (4.30) law and turns its thrust vector ``u`` into an attitude + thrust
setpoint (4.31) with the heading held.  Nothing here sends anything; the
act stage (``act.py``) does, in the order given.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from flightmath.quaternion import from_euler
from flightmath.vehicle import GRAVITY_M_S2, Vehicle

from .. import mission as ms
from ..control import odometry
from ..control.flow_control import (FlowControlState, FlowGains, climb, height_scale, hover,
                                    landing)
from ..control.thrust_vector import AttitudeSetpoint, attitude_from_thrust_vector
from .perceive import Percept

FLOW_PHASES = (ms.Phase.CLIMB, ms.Phase.HOVER, ms.Phase.LAND)
FRAME_DT_S = 1.0 / 25.0          # the first flow step's dt (the camera's frame interval)
DT_MIN_S, DT_MAX_S = 1e-3, 0.2   # a flow step's dt is clamped to this (a stalled source)
THRUST_MIN_WEIGHT = 0.1          # the setpoint's thrust floor, a fraction of the weight
THRUST_MAX_AVAILABLE = 0.9       # and its ceiling, a fraction of the rotors' maximum
BRIDGE_TAU_S = 0.5               # a bridged estimate's lateral flow decays with this
BRIDGE_SCALE_MAX = 3.0           # and the sonar's rescaling of it is clamped to this

_LAWS = {ms.Law.HOVER: hover, ms.Law.LAND: landing}


# -- what the act stage carries out --------------------------------------------------------
@dataclass(frozen=True)
class SetMode:
    mode: str                          # the vehicle mode's name


@dataclass(frozen=True)
class Arm:
    pass


@dataclass(frozen=True)
class Disarm:
    pass


@dataclass(frozen=True)
class Setpoint:
    """SET_ATTITUDE_TARGET: attitude, thrust as a fraction of the rotors' maximum,
    and the frame capture time it answers (None: no frame behind it)."""
    q: np.ndarray
    thrust_frac: float
    t_ref_vehicle_s: float | None = None


@dataclass(frozen=True)
class ThrottleOverride:
    us: int                            # RC3; the vehicle drops an override after 1 s


Action = SetMode | Arm | Disarm | Setpoint | ThrottleOverride


@dataclass(frozen=True)
class ControlContext:
    """What the control stage is given once: the airframe, the gains, the mission."""
    vehicle: Vehicle
    gains: FlowGains
    mission: ms.MissionParams
    max_tilt_rad: float


@dataclass(frozen=True)
class ControlState:
    law: ms.Law | None = None          # the flow law flying (kept through HOLD)
    ctrl: FlowControlState = field(default_factory=lambda: FlowControlState(np.zeros(3)))
    yaw_hold_rad: float = 0.0
    throttle_us: int | None = None     # the RC3 override to keep refreshing, if any
    last_flow_t_s: float | None = None
    saturated: tuple[bool, bool, bool] = (False, False, False)
    last_setpoint: tuple | None = None  # (q, thrust_frac) last sent on flow
    odo: odometry.FlowOdometry | None = None
    odo_h0_m: float = math.nan         # the sonar height when the odometry started
    last_w: tuple | None = None        # (w_ned, t_s, sonar h) of the last valid estimate


@dataclass(frozen=True)
class BridgedEstimate:
    """What stands in for the flow while it is invalid (:func:`bridge`)."""
    t_s: float
    w_ned: np.ndarray


def bridge(last_w: tuple, t_s: float, h_m: float,
           h_rate_m_s: float = math.nan) -> BridgedEstimate | None:
    """The last valid flow carried over a loss of flow, from what is still known.

    ``w = (v - v_t)/d``: the vertical part is measured when the sonar's range rate is
    known (``w_z = -dh/dt / h``, the closing speed on the deck, :class:`.closing.ClosingSpeed`);
    otherwise, with the relative velocity taken as unchanged, the sonar's height ``h``
    rescales the last one, ``w = w_last h_last / h`` (toward the deck it grows, so the
    landing law brakes instead of descending blind).  The lateral part is rescaled and
    decays to zero with ``BRIDGE_TAU_S`` (the attitude loop levels the vehicle meanwhile).
    None when the sonar (now or then) has no reading."""
    w_last, t_last, h_last = last_w
    if not (math.isfinite(h_m) and math.isfinite(h_last) and h_m > 0.0 and h_last > 0.0):
        return None
    scale = min(h_last / h_m, BRIDGE_SCALE_MAX)
    decay = math.exp(-max(t_s - t_last, 0.0) / BRIDGE_TAU_S)
    w = np.asarray(w_last, dtype=float) * scale
    w[:2] *= decay
    if math.isfinite(h_rate_m_s):
        w[2] = -h_rate_m_s / h_m
    return BridgedEstimate(t_s, w)


@dataclass(frozen=True)
class Control:
    """One step's output: ``commands`` (the mission's, in order) go out before the
    act stage's keep-up, ``flight`` (override or setpoint) after it -- the byte
    order a lockstep run depends on."""
    commands: tuple
    flight: tuple
    on_flow: bool
    u: np.ndarray | None = None
    sp: AttitudeSetpoint | None = None
    w: np.ndarray | None = None        # the flow the law ran on (measured or bridged)
    bridged: bool = False


def spool_down(ctx: ControlContext, yaw_hold_rad: float, now: float,
               confirmed_s: float | None) -> Setpoint:
    """On the deck: level, heading held; thrust ``settle_thrust`` of the weight
    until the mission confirms the contact, then ramped over ``spool_down_s``
    to ``spool_down_thrust``."""
    p, v = ctx.mission, ctx.vehicle
    weight = v.mass_kg * GRAVITY_M_S2 / v.max_collective_thrust_n
    a = 0.0 if confirmed_s is None else min(1.0, max(0.0, (now - confirmed_s) / p.spool_down_s))
    frac = p.settle_thrust + a * (p.spool_down_thrust - p.settle_thrust)
    return Setpoint(from_euler(0.0, 0.0, yaw_hold_rad), frac * weight)


def flow_setpoint(state: ControlState, est, h_m: float, ctx: ControlContext):
    """One flow step: the law ``state.law`` on ``est.w_ned`` -> ``(state, u, sp)``.
    ``h_m``: the sonar range for the gain schedule (NaN: none)."""
    dt = FRAME_DT_S if state.last_flow_t_s is None else \
        min(max(est.t_s - state.last_flow_t_s, DT_MIN_S), DT_MAX_S)
    m, g = ctx.vehicle.mass_kg, ctx.gains
    # The integrals learn from measured flow only: a bridge is a prediction, and its
    # errors are one-sided (the flow is lost as the deck closes in, and the held rate says
    # closing after the deck has turned), which taught the landing integral to hover
    # 3-25 cm over a heaving brick deck for 100 s.  Frozen as on a saturated axis.
    bridged = isinstance(est, BridgedEstimate)
    frozen = (True, True, True) if bridged else state.saturated
    p = ctx.mission
    if (bridged and state.law == ms.Law.LAND and state.last_w is not None
            and est.t_s - state.last_w[1] > p.land_blind_after_s and h_m > 0.0):
        # Blind for a while (a textureless deck): close at least at land_blind_speed, or
        # the attitude's tenth of a degree carries the vehicle off the deck meanwhile (tiles,
        # static deck: 4 of 10 landings ended on the floor beside it).  A taper to a third
        # over the last 0.15 m landed harder over the sine deck (0.27-0.30 m/s, 0.24-0.25
        # without): the deck's heave, not the descent, sets that contact.
        g = replace(g, landing_w_star_1_s=max(g.landing_w_star_1_s, p.land_blind_speed_m_s / h_m))
    if state.law == ms.Law.CLIMB:
        u, ctrl = climb(state.ctrl, est.w_ned, dt, m, g, frozen, h_m,
                        ctx.mission.takeoff_height_m)
    else:
        u, ctrl = _LAWS[state.law](state.ctrl, est.w_ned, dt, m, g, frozen, h_m)
    if bridged and state.last_w is not None:
        # The lateral integral holds a trim force (a centre-of-mass offset, a wind, the
        # observer's tilt error): hold that force, ``c(h_last) ki I``, not the integral, whose
        # part the gain schedule ``c(h)`` scales with the height -- at a quarter of it,
        # descending blind over tiles from 0.55 m lost the trim and drifted off the deck.
        held = height_scale(g, state.last_w[2]) - height_scale(g, h_m)
        u = u.copy()
        u[:2] += held * np.asarray(g.ki_n)[:2] * np.asarray(state.ctrl.integral)[:2]
    sp = attitude_from_thrust_vector(u, state.yaw_hold_rad, ctx.max_tilt_rad,  # (4.31)
                                     THRUST_MIN_WEIGHT * m * GRAVITY_M_S2,
                                     THRUST_MAX_AVAILABLE * ctx.vehicle.max_collective_thrust_n)
    if state.odo is None:
        odo, h0 = odometry.start(est.t_s, est.w_ned), h_m
    else:
        odo, h0 = odometry.update(state.odo, est.t_s, est.w_ned), state.odo_h0_m
    last_w = state.last_w if isinstance(est, BridgedEstimate) else (est.w_ned, est.t_s, h_m)
    state = replace(state, ctrl=ctrl, last_flow_t_s=est.t_s, saturated=sp.saturated_axes,
                    last_setpoint=(sp.q, sp.thrust_n / ctx.vehicle.max_collective_thrust_n),
                    odo=odo, odo_h0_m=h0, last_w=last_w)
    return state, u, sp


def _command(state: ControlState, cmd: ms.Command, p: Percept, ctx: ControlContext):
    """``(state, action or None)`` for one of the mission's commands."""
    k = cmd.kind
    if k == ms.CommandKind.MODE:
        return state, SetMode(cmd.value)
    if k == ms.CommandKind.ARM:
        return state, Arm()
    if k == ms.CommandKind.DISARM:
        return state, Disarm()
    if k == ms.CommandKind.SPOOL_DOWN:
        return state, spool_down(ctx, state.yaw_hold_rad, p.now, cmd.value)
    if k == ms.CommandKind.THROTTLE:
        return replace(state, throttle_us=int(cmd.value)), None
    if k == ms.CommandKind.FLOW:
        if state.law is None:       # the x-y integral carries over climb -> hover -> land
            state = replace(state, ctrl=FlowControlState(np.zeros(3)))
        yaw = state.yaw_hold_rad if p.yaw_now_rad is None else p.yaw_now_rad
        return replace(state, law=ms.Law(cmd.value), yaw_hold_rad=yaw), None
    raise ValueError(f"unknown mission command {cmd!r}")


def control(state: ControlState, phase: ms.Phase, commands, p: Percept,
            ctx: ControlContext) -> tuple[ControlState, Control]:
    actions = []
    for cmd in commands:
        state, action = _command(state, cmd, p, ctx)
        if action is not None:
            actions.append(action)
    on_flow = phase in FLOW_PHASES and state.law is not None
    if not on_flow and phase != ms.Phase.HOLD:
        state = replace(state, law=None)
    flight, u, sp, w, bridged_now = [], None, None, None, False
    if not on_flow:
        if state.throttle_us is not None:
            flight.append(ThrottleOverride(state.throttle_us))
    elif not p.flow_valid:
        # Ride out a loss of flow (the mission decides for how long): on the last estimate
        # carried over by the sonar (bridge) when there is a frame time and a sonar range,
        # else on the last setpoint.
        bridged = None
        if state.last_w is not None and p.t_frame is not None:
            bridged = bridge(state.last_w, p.t_frame, p.sonar_h_m, p.sonar_rate_m_s)
        if bridged is not None:
            state, u, sp = flow_setpoint(state, bridged, p.sonar_h_m, ctx)
            flight.append(Setpoint(*state.last_setpoint, t_ref_vehicle_s=p.t_frame))
            w, bridged_now = bridged.w_ned, True
        elif state.last_setpoint is not None:
            flight.append(Setpoint(*state.last_setpoint))
    else:
        state, u, sp = flow_setpoint(state, p.est, p.sonar_h_m, ctx)
        flight.append(Setpoint(*state.last_setpoint, t_ref_vehicle_s=p.t_frame))
        w = p.est.w_ned
    return state, Control(tuple(actions), tuple(flight), on_flow, u, sp, w, bridged_now)
