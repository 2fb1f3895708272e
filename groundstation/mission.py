"""The mission as a pure state machine: observations in, commands out.

    CONNECT -> WAIT_TELEMETRY -> ARM -> TAKEOFF -> HOVER -> LAND -> TOUCHDOWN -> DONE

* WAIT_TELEMETRY: heartbeat, attitude and sonar fresh, clock synchronised.
* ARM: ALT_HOLD with the throttle channel overridden low, then arm (retried).
* TAKEOFF: ALT_HOLD on the sonar; the throttle channel is overridden above
  centre (climb) until the sonar reads the take-off height, then centred.
* HOVER: GUIDED_NOGPS; the flow hover law (4.29) for ``hover_s`` (or until
  the operator says land); mission "hover" stays here until told.
* LAND: GUIDED_NOGPS; the flow landing law (4.30).
* TOUCHDOWN: the vehicle disarmed itself (its land detector) or the sonar
  reads the gear on the deck with no closing speed: disarm, DONE.

Invalid flow while flying on flow: hold level on the sonar (ALT_HOLD with the
throttle centred), and LAND (the vehicle's own sonar descent) if the flow
stays invalid for ``invalid_flow_land_s``.  The operator can, at any moment:
``hold`` (ALT_HOLD, centred), ``land`` (go to LAND phase), ``abort`` (level
and descend: the vehicle's LAND mode), ``disarm``.

No I/O here: :func:`step` maps ``(MissionState, Observation)`` to a new
state and a list of :class:`Command` for the caller to send.  A "throttle"
command sets the RC3 override the caller keeps refreshing (the vehicle drops
an override after 1 s); "flow" selects which flow law feeds the setpoints.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from enum import Enum

from flightmath.params import spec


class Phase(str, Enum):
    CONNECT = "CONNECT"
    WAIT_TELEMETRY = "WAIT_TELEMETRY"
    ARM = "ARM"
    TAKEOFF = "TAKEOFF"
    HOVER = "HOVER"
    LAND = "LAND"
    HOLD = "HOLD"            # level on the sonar (operator or invalid flow)
    ABORT = "ABORT"          # the vehicle's own LAND mode
    TOUCHDOWN = "TOUCHDOWN"
    DONE = "DONE"


@dataclass(frozen=True)
class MissionParams:
    mission: str = spec("land", choices=("hover", "land"))
    takeoff_height_m: float = spec(1.0, gt=0.2, le=5.0, unit="m", doc="sonar height")
    hover_s: float = spec(20.0, ge=0.0, le=3600.0, unit="s")
    takeoff_throttle_us: int = spec(1700, ge=1500, le=1900, unit="us", doc="RC3 override while climbing")
    centre_throttle_us: int = spec(1500, ge=1400, le=1600, unit="us")
    telemetry_timeout_s: float = spec(0.5, gt=0.0, le=5.0, unit="s")
    invalid_flow_hold_s: float = spec(0.12, ge=0.0, le=5.0, unit="s",
                                      doc="invalid this long: hold on the sonar (the vehicle's "
                                          "own setpoint timeout is 0.2 s)")
    invalid_flow_land_s: float = spec(3.0, gt=0.0, le=60.0, unit="s")
    touchdown_height_m: float = spec(0.22, gt=0.0, le=1.0, unit="m", doc="sonar with the gear down")
    touchdown_hold_s: float = spec(0.5, gt=0.0, le=10.0, unit="s")
    arm_retry_s: float = spec(1.0, gt=0.0, le=10.0, unit="s")


@dataclass(frozen=True)
class Observation:
    t_s: float
    connected: bool
    armed: bool = False
    mode: str = ""
    attitude_age_s: float = float("inf")
    sonar_age_s: float = float("inf")
    sonar_m: float = float("nan")
    synced: bool = False
    flow_valid: bool = False
    operator: str | None = None       # "hold", "land", "abort", "disarm"


@dataclass(frozen=True)
class Command:
    kind: str                          # "mode", "arm", "disarm", "throttle", "flow"
    value: object = None


@dataclass(frozen=True)
class MissionState:
    phase: Phase = Phase.CONNECT
    since_s: float = 0.0
    last_arm_try_s: float = -1e9
    invalid_since_s: float | None = None
    touchdown_since_s: float | None = None
    resume: Phase | None = None        # where HOLD goes back to when flow returns
    log: tuple[str, ...] = field(default_factory=tuple)


def _go(state: MissionState, phase: Phase, t: float, why: str, **kw) -> MissionState:
    return replace(state, phase=phase, since_s=t, log=state.log + (f"{t:7.2f} {phase.value}: {why}",),
                   **kw)


def step(state: MissionState, obs: Observation, p: MissionParams) -> tuple[MissionState, list[Command]]:
    t, cmds = obs.t_s, []
    ph = state.phase
    if ph == Phase.DONE:
        return state, cmds
    # Operator commands win at any moment.
    if obs.operator == "disarm":
        return _go(state, Phase.DONE, t, "operator disarm"), [Command("disarm")]
    if obs.operator == "abort" and ph not in (Phase.ABORT, Phase.TOUCHDOWN):
        return _go(state, Phase.ABORT, t, "operator abort"), [Command("mode", "LAND")]
    if obs.operator == "hold" and ph in (Phase.TAKEOFF, Phase.HOVER, Phase.LAND):
        return (_go(state, Phase.HOLD, t, "operator hold", resume=None),
                [Command("mode", "ALT_HOLD"), Command("throttle", p.centre_throttle_us)])
    if obs.operator == "land" and ph in (Phase.TAKEOFF, Phase.HOVER, Phase.HOLD):
        return _go(state, Phase.LAND, t, "operator land"), [Command("mode", "GUIDED_NOGPS"),
                                                            Command("flow", "land")]
    telemetry_ok = (obs.connected and obs.synced and obs.attitude_age_s < p.telemetry_timeout_s
                    and obs.sonar_age_s < p.telemetry_timeout_s)

    if ph == Phase.CONNECT:
        if obs.connected:
            return _go(state, Phase.WAIT_TELEMETRY, t, "heartbeat"), cmds
    elif ph == Phase.WAIT_TELEMETRY:
        if telemetry_ok:
            return _go(state, Phase.ARM, t, "telemetry healthy"), [Command("mode", "ALT_HOLD"),
                                                                   Command("throttle", 1100)]
    elif ph == Phase.ARM:
        if obs.armed:
            return _go(state, Phase.TAKEOFF, t, "armed"), [Command("throttle", p.takeoff_throttle_us)]
        if t - state.last_arm_try_s >= p.arm_retry_s:
            return replace(state, last_arm_try_s=t), [Command("mode", "ALT_HOLD"), Command("arm")]
    elif ph == Phase.TAKEOFF:
        if obs.sonar_m >= p.takeoff_height_m:
            return (_go(state, Phase.HOVER, t, f"sonar {obs.sonar_m:.2f} m"),
                    [Command("throttle", p.centre_throttle_us), Command("mode", "GUIDED_NOGPS"),
                     Command("flow", "hover")])
        return state, [Command("throttle", p.takeoff_throttle_us)]
    elif ph in (Phase.HOVER, Phase.LAND):
        if not obs.flow_valid:
            since = state.invalid_since_s if state.invalid_since_s is not None else t
            if t - since < p.invalid_flow_hold_s:   # a dropped frame or two: ride it out
                return replace(state, invalid_since_s=since), cmds
            return (_go(state, Phase.HOLD, t, "flow invalid: level on the sonar", resume=ph,
                        invalid_since_s=since),
                    [Command("mode", "ALT_HOLD"), Command("throttle", p.centre_throttle_us)])
        if state.invalid_since_s is not None:
            state = replace(state, invalid_since_s=None)
        if not obs.armed:
            return _go(state, Phase.TOUCHDOWN, t, "vehicle disarmed itself"), cmds
        if ph == Phase.HOVER and p.mission == "land" and t - state.since_s >= p.hover_s:
            return _go(state, Phase.LAND, t, "hover done"), [Command("flow", "land")]
        if ph == Phase.LAND:
            down = obs.sonar_m <= p.touchdown_height_m
            since = state.touchdown_since_s if down and state.touchdown_since_s is not None else (
                t if down else None)
            if since is not None and t - since >= p.touchdown_hold_s:
                return _go(state, Phase.TOUCHDOWN, t, "gear on the deck"), [Command("disarm")]
            return replace(state, touchdown_since_s=since), cmds
    elif ph == Phase.HOLD:
        if state.resume is not None and obs.flow_valid:
            return (_go(state, state.resume, t, "flow valid again", resume=None, invalid_since_s=None),
                    [Command("mode", "GUIDED_NOGPS"),
                     Command("flow", "land" if state.resume == Phase.LAND else "hover")])
        if (state.invalid_since_s is not None
                and t - state.invalid_since_s >= p.invalid_flow_land_s):
            return _go(state, Phase.ABORT, t, "flow invalid too long: LAND"), [Command("mode", "LAND")]
    elif ph == Phase.ABORT:
        if not obs.armed:
            return _go(state, Phase.DONE, t, "landed and disarmed"), cmds
    elif ph == Phase.TOUCHDOWN:
        if not obs.armed:
            return _go(state, Phase.DONE, t, "disarmed"), cmds
        return state, [Command("disarm")]
    return state, cmds
