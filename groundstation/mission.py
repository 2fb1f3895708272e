"""The mission as a pure state machine: observations in, commands out.

    CONNECT -> WAIT_TELEMETRY -> ARM -> TAKEOFF -> CLIMB -> HOVER -> LAND -> TOUCHDOWN -> DONE

* WAIT_TELEMETRY: heartbeat, attitude and sonar fresh, clock synchronised.
* ARM: ALT_HOLD with the throttle channel overridden low, then arm (retried).
* TAKEOFF: ALT_HOLD on the sonar; the throttle channel is overridden above
  centre (climb) until the vehicle is off the deck (``climb_start_m``) and
  the flow is valid.
* CLIMB: GUIDED_NOGPS; the climb law (x, y held on flow, z climbing on the
  flow divergence) to the take-off height: ALT_HOLD has no position hold,
  and 0.4 m of drift is enough to put a foot over the deck's edge.
* HOVER: GUIDED_NOGPS; the flow hover law (4.29) for ``hover_s`` (or until
  the operator says land); mission "hover" stays here until told.
* LAND: GUIDED_NOGPS; the flow landing law (4.30).
* TOUCHDOWN: the gear is on the deck -- the sonar at touchdown height and
  the flow's closing speed stopping at once (an impact: a rising deck
  hitting the gear; the sonar within ``impact_margin_m``), turning from closing
  to opening in one frame at the sonar's minimum (gear that met a rising deck
  at its crest, at its speed, as the deck turns away) or showing none for
  ``contact_still_frames`` frames over two readings (or the sonar alone for
  ``contact_readings`` readings in a row: it is noisy).  Level attitude;
  thrust ``settle_thrust`` of the weight (a gentle sink) until the contact
  is confirmed (the impact itself, or ``confirm_readings`` of the last
  ``confirm_window`` new sonar readings at the deck), then ramped over ``spool_down_s`` to ``spool_down_thrust``
  (which keeps the gear on a heaving deck: no bounce); disarm
  ``touchdown_hold_s`` after the confirmation; back to LAND if none comes
  within ``confirm_timeout_s``.  The vehicle disarming itself (its land
  detector) ends here too.

Invalid flow while flying on flow: ridden out on the last flow estimate carried
over by the sonar (``flight/control.py``'s ``bridge``) for ``invalid_flow_hold_s``
(``land_blind_max_s`` in LAND below ``land_blind_height_m``, where the camera may lose
the deck), then hold level on the sonar (ALT_HOLD with the
throttle centred); back to the flow law after ``resume_valid_frames`` valid
frames in a row (default 1), or LAND (the vehicle's own sonar descent) if the flow stays
invalid for ``invalid_flow_land_s``.

The vehicle leaving GUIDED_NOGPS by itself while the mission flies on flow
(its setpoint-timeout failsafe goes to ALT_HOLD, its ground-station-loss
failsafe to LAND, a safety pilot's mode switch to anything) is seen on its
heartbeat and never fought: LAND -> ABORT (it lands itself); any other mode ->
HOLD with the throttle centred, with no way back but the operator's ``land``.  The operator can, at any moment:
``hold`` (ALT_HOLD, centred), ``land`` (go to LAND phase), ``abort`` (level
and descend: the vehicle's LAND mode), ``disarm``.

No I/O here: :func:`step` maps ``(MissionState, Observation)`` to a new
state and a list of :class:`Command` for the caller to carry out.  A
``THROTTLE`` command sets the RC3 override the caller keeps refreshing (the
vehicle drops an override after 1 s); ``FLOW`` selects which :class:`Law`
feeds the setpoints.  Kinds, laws and operator commands are ``StrEnum``s: they
compare equal to, and print as, the words the logs and recordings have always
used ("mode", "land", ...).
"""
from __future__ import annotations

import math

from dataclasses import dataclass, field, replace
from enum import Enum, StrEnum

from flightmath.params import ConfigError, spec


class Phase(str, Enum):
    CONNECT = "CONNECT"
    WAIT_TELEMETRY = "WAIT_TELEMETRY"
    ARM = "ARM"
    TAKEOFF = "TAKEOFF"
    CLIMB = "CLIMB"          # flow: hold the spot, climb to the take-off height
    HOVER = "HOVER"
    LAND = "LAND"
    HOLD = "HOLD"            # level on the sonar (operator or invalid flow)
    ABORT = "ABORT"          # the vehicle's own LAND mode
    TOUCHDOWN = "TOUCHDOWN"
    DONE = "DONE"


class Law(StrEnum):
    """Which flow law feeds the setpoints (groundstation.control.flow_control)."""
    CLIMB = "climb"          # x-y hover, z climbing on the divergence
    HOVER = "hover"          # (4.29)
    LAND = "land"            # (4.30), gain-scheduled on height


class CommandKind(StrEnum):
    MODE = "mode"            # value: the vehicle mode's name, e.g. "ALT_HOLD"
    ARM = "arm"
    DISARM = "disarm"
    THROTTLE = "throttle"    # value: the RC3 override, us
    FLOW = "flow"            # value: a Law
    SPOOL_DOWN = "spool_down"  # value: when the contact was confirmed (s), or None


class Operator(StrEnum):
    """What the operator can ask for at any moment (groundstation.operator)."""
    HOLD = "hold"            # ALT_HOLD, throttle centred
    LAND = "land"            # the flow landing
    ABORT = "abort"          # the vehicle's own LAND mode
    DISARM = "disarm"


@dataclass(frozen=True)
class MissionParams:
    mission: str = spec("land", choices=("hover", "land"))
    takeoff_height_m: float = spec(1.0, gt=0.2, le=5.0, unit="m", doc="sonar height")
    hover_s: float = spec(20.0, ge=0.0, le=3600.0, unit="s")
    climb_start_m: float = spec(0.3, gt=0.0, le=5.0, unit="m",
                                doc="sonar height where flow control takes the climb over")
    climb_done_m: float = spec(0.05, ge=0.0, le=1.0, unit="m",
                               doc="CLIMB ends this close below the take-off height")
    takeoff_throttle_us: int = spec(1700, ge=1500, le=1900, unit="us", doc="RC3 override while climbing")
    centre_throttle_us: int = spec(1500, ge=1400, le=1600, unit="us")
    telemetry_timeout_s: float = spec(0.5, gt=0.0, le=5.0, unit="s")
    invalid_flow_hold_s: float = spec(0.12, ge=0.0, le=5.0, unit="s",
                                      doc="invalid this long: hold on the sonar (the vehicle's "
                                          "own setpoint timeout is 0.2 s)")
    invalid_flow_land_s: float = spec(3.0, gt=0.0, le=60.0, unit="s")
    land_blind_height_m: float = spec(0.7, ge=0.0, le=2.0, unit="m",
                                      doc="LAND below this sonar height: invalid flow is "
                                          "bridged (flight/control.py's bridge) for up to "
                                          "land_blind_max_s, or land_sonar_max_s while the "
                                          "sonar's rate is known, not a HOLD: this close the "
                                          "camera may lose the deck (blur, magnification, a "
                                          "floor tile filling the view)")
    land_blind_max_s: float = spec(1.5, ge=0.0, le=10.0, unit="s",
                                   doc="the bridge on the last flow rescaled by the sonar")
    land_blind_speed_m_s: float = spec(0.1, ge=0.0, le=1.0, unit="m/s",
                                       doc="a descent blind for over land_blind_after_s closes "
                                           "at least this fast (w* h is 0.05 m/s at 0.5 m: 13 s "
                                           "to the deck, and 0.1 deg of attitude error drifts "
                                           "1.7 m in them; at 0.1 m/s 4 s, 0.16 m); 0: w* alone")
    land_blind_after_s: float = spec(1.0, ge=0.0, le=10.0, unit="s",
                                     doc="flow lost this long: blind (a brick deck's flicker "
                                         "of a few frames is not)")
    land_sonar_max_s: float = spec(25.0, ge=0.0, le=60.0, unit="s",
                                   doc="the bridge with the vertical flow measured by the "
                                       "closing-speed filter (the lateral decays to none): "
                                       "from 0.7 m at w* = 0.1 1/s the gear is ln(0.7/0.152)/"
                                       "0.1 = 15 s away")
    resume_valid_frames: int = spec(1, ge=1, le=100,
                                    doc="valid flow frames in a row before HOLD hands back to the "
                                        "flow law; more stops flow valid one frame in two from "
                                        "toggling HOVER/HOLD, but each HOLD lasts longer (3 made "
                                        "a fixed-gain landing bounce: 0.18 m, not 0.02 m)")
    touchdown_height_m: float = spec(0.16, gt=0.0, le=1.0, unit="m",
                                     doc="sonar with the gear down (its 6 in minimum reads 0.152)")
    touchdown_hold_s: float = spec(0.7, gt=0.0, le=10.0, unit="s",
                                   doc="from confirmed contact to disarm (spooling down)")
    settle_thrust: float = spec(0.95, gt=0.0, le=1.0,
                                doc="thrust until the contact is confirmed, as a fraction of "
                                    "the weight: the sonar cannot tell the last cm, sink "
                                    "gently; below 1 - a/g for a deck heaving at a (the "
                                    "thesis's: 0.36 m/s^2, 0.963), or the deck falls away from "
                                    "the gear (0.985 hopped on it, unconfirmed, off its edge)")
    confirm_readings: int = spec(4, ge=1, le=100,
                                 doc="new sonar readings at the deck, of the last "
                                     "confirm_window after contact, that confirm it")
    confirm_window: int = spec(6, ge=1, le=100,
                               doc="readings the confirmation counts over: the EZ0's inch of "
                                   "noise reads 7 in on the deck one time in three, and 4 in a "
                                   "row failed a brick deck's landing for 1.5 s, sitting on it")
    confirm_timeout_s: float = spec(1.5, gt=0.0, le=10.0, unit="s",
                                    doc="unconfirmed this long: not a landing, descend again")
    contact_readings: int = spec(8, ge=1, le=100,
                                 doc="consecutive sonar readings at touchdown height = contact")
    contact_still_frames: int = spec(3, ge=1, le=100,
                                     doc="or frames in a row at it with the flow still")
    impact_drop_1_s: float = spec(0.3, gt=0.0, le=10.0, unit="1/s",
                                  doc="w_z falling this much in one frame at the deck: impact "
                                      "(in the air the law moves it by < 0.1 a frame)")
    impact_margin_m: float = spec(0.03, ge=0.0, le=0.5, unit="m",
                                  doc="an impact counts with the sonar this far above touchdown height")
    still_flow_1_s: float = spec(0.04, gt=0.0, le=1.0, unit="1/s",
                                 doc="|w_z| below this: riding the deck (the law holds w* = 0.1)")
    touchdown_release_m: float = spec(0.08, gt=0.0, le=1.0, unit="m",
                                      doc="sonar this far above touchdown height: not landed")
    spool_down_thrust: float = spec(0.3, ge=0.0, lt=1.0,
                                    doc="thrust after settling, as a fraction of the weight "
                                        "(keeps the gear on a heaving deck)")
    spool_down_s: float = spec(0.3, gt=0.0, le=10.0, unit="s",
                               doc="ramp from settle to spool once the contact is confirmed")
    arm_retry_s: float = spec(1.0, gt=0.0, le=10.0, unit="s")

    def __post_init__(self):
        if self.confirm_window < self.confirm_readings:
            raise ConfigError("", "confirm_window", f"{self.confirm_window} readings can never "
                              f"hold confirm_readings = {self.confirm_readings}")


@dataclass(frozen=True)
class Observation:
    t_s: float
    connected: bool
    armed: bool = False
    mode: str = ""
    attitude_age_s: float = float("inf")
    sonar_age_s: float = float("inf")
    sonar_m: float = float("nan")
    sonar_t_s: float | None = None     # the reading's vehicle time (tells new readings apart)
    sonar_rate_m_s: float = float("nan")   # the range's rate (m/s), NaN when not known
    w_z: float | None = None           # this frame's flow divergence (when valid)
    synced: bool = False
    flow_valid: bool = False
    operator: Operator | None = None


@dataclass(frozen=True)
class Command:
    kind: CommandKind
    value: object = None


@dataclass(frozen=True)
class MissionState:
    phase: Phase = Phase.CONNECT
    since_s: float = 0.0
    last_arm_try_s: float = -1e9
    invalid_since_s: float | None = None
    touchdown_since_s: float | None = None
    contact_readings: int = 0          # consecutive sonar readings at touchdown height
    recent_low: tuple = ()             # TOUCHDOWN: the last new readings, at the deck or not
    still_frames: int = 0              # consecutive frames there with no closing speed
    impact: bool = False               # this frame's w_z dropped at once, at the deck
    turned: bool = False               # this frame's w_z turned from closing to opening there
    confirmed_s: float | None = None   # TOUCHDOWN: when the contact was confirmed
    last_w_z: float | None = None
    sonar_t_s: float | None = None     # vehicle time of the last sonar reading counted
    resume: Phase | None = None        # where HOLD goes back to when flow returns
    valid_run: int = 0                 # HOLD: valid flow frames in a row
    guided_seen: bool = False          # the heartbeat has shown GUIDED_NOGPS since our last mode command
    log: tuple[str, ...] = field(default_factory=tuple)


FLIGHT_MODE = "GUIDED_NOGPS"     # the vehicle mode the flow phases fly in
RESUME_LAW = {Phase.LAND: Law.LAND, Phase.CLIMB: Law.CLIMB}   # HOLD -> the phase it left
MISSION_LOG_KEPT = 256   # the newest lines of MissionState.log (a flight of any length)


def _logged(log: tuple[str, ...], line: str) -> tuple[str, ...]:
    return (log + (line,))[-MISSION_LOG_KEPT:]


def _go(state: MissionState, phase: Phase, t: float, why: str, **kw) -> MissionState:
    return replace(state, phase=phase, since_s=t, log=_logged(state.log, f"{t:7.2f} {phase.value}: {why}"),
                   **kw)


def _count_contact(state: MissionState, obs: Observation, p: MissionParams) -> MissionState:
    """Update the two contact counters: new sonar readings at touchdown
    height in a row, and flow frames in a row that show no closing speed
    (``|w_z| < still_flow``; a deck falling away shows w_z < 0, not contact)
    while the sonar reads touchdown height, and whether the closing speed
    stopped at once this frame (an impact: a rising deck hitting the gear).
    The impact compares two frames in a row only: across invalid frames the law
    and the deck move w_z by more than ``impact_drop`` (a heaving deck falling
    away over a gap of 0.3 s read as an impact, and the spool-down from 2 cm
    over the deck landed at 0.59 m/s)."""
    low = obs.sonar_m <= p.touchdown_height_m
    if obs.sonar_t_s != state.sonar_t_s:
        state = replace(state, sonar_t_s=obs.sonar_t_s,
                        contact_readings=state.contact_readings + 1 if low else 0,
                        recent_low=(state.recent_low + (low,))[-p.confirm_window:])
    valid = obs.flow_valid and obs.w_z is not None
    still = low and valid and abs(obs.w_z) < p.still_flow_1_s
    # An impact needs the deck within reach, with the sonar's inch of noise.
    near = obs.sonar_m <= p.touchdown_height_m + p.impact_margin_m
    # How much the closing speed fell since the frame before, when it was closing then
    # (w_z > 0) and both frames are valid; 0 otherwise.
    closing_before = valid and state.last_w_z is not None and state.last_w_z > 0.0
    drop = state.last_w_z - obs.w_z if closing_before else 0.0
    # It stopped at once: an impact.
    impact = near and drop > p.impact_drop_1_s
    # It turned to opening in one frame at the sonar's minimum: the gear met a rising deck
    # as it slowed at its crest (they matched speeds, then the deck fell away from under it:
    # land_sine, seed 0).  In the air the landing law holds w_z at w* > 0, so it turns at
    # the deck only; by more than still flow, so that tracking a falling deck an inch above
    # it (w_z ~ 0 in noise) is not one.
    turned = low and closing_before and obs.w_z <= 0.0 and drop >= p.still_flow_1_s
    return replace(state, still_frames=state.still_frames + 1 if still else 0,
                   impact=impact, turned=turned, last_w_z=obs.w_z if valid else None)


def _contact(state: MissionState, obs: Observation, p: MissionParams) -> str:
    """Why the gear is on the deck ('' if it is not).  The landing law keeps
    ``w_z`` at ``w* > 0`` in the air: at the sonar's minimum with no closing
    speed, the deck is carrying it (static or heaving alike).  The sonar alone
    (~1 in rms noise) needs a longer run of readings to be believed."""
    if state.impact:
        return f"contact: sonar {obs.sonar_m:.2f} m, closing speed stopped at once (impact)"
    if state.turned:
        return f"contact: sonar {obs.sonar_m:.2f} m, closing speed turned to opening"
    if state.still_frames >= p.contact_still_frames and state.contact_readings >= 2:
        return f"contact: sonar {obs.sonar_m:.2f} m, flow still x{state.still_frames}"
    if state.contact_readings >= p.contact_readings:
        return f"contact: sonar {obs.sonar_m:.2f} m x{state.contact_readings}"
    return ""


def step(state: MissionState, obs: Observation, p: MissionParams) -> tuple[MissionState, list[Command]]:
    """One observation: the new state and the commands to carry out."""
    if state.phase in (Phase.CLIMB, Phase.HOVER, Phase.LAND) and obs.mode:
        if obs.mode == FLIGHT_MODE:
            if not state.guided_seen:
                state = replace(state, guided_seen=True)
        elif state.guided_seen:
            return _vehicle_left_guided(state, obs, p)
    state, cmds = _step(state, obs, p)
    if state.guided_seen and any(c.kind == CommandKind.MODE for c in cmds):
        # A mode just asked for: until the heartbeat shows GUIDED_NOGPS again, the
        # mode it shows is the old one, not the vehicle's doing.
        state = replace(state, guided_seen=False)
    return state, cmds


def _vehicle_left_guided(state: MissionState, obs: Observation, p: MissionParams):
    t = obs.t_s
    if obs.mode == "LAND":
        return _go(state, Phase.ABORT, t, "vehicle switched to LAND by itself (a failsafe?): "
                   "it lands; not fought", guided_seen=False), []
    return (_go(state, Phase.HOLD, t, f"vehicle switched to {obs.mode} by itself (a failsafe or "
                f"the pilot): holding on the sonar, not fought; 'land' resumes",
                resume=None, invalid_since_s=None, guided_seen=False),
            [Command(CommandKind.THROTTLE, p.centre_throttle_us)])


def _step(state: MissionState, obs: Observation, p: MissionParams) -> tuple[MissionState, list[Command]]:
    t, cmds = obs.t_s, []
    ph = state.phase
    if ph == Phase.DONE:
        return state, cmds
    # Operator commands win at any moment.
    if obs.operator == Operator.DISARM:
        return _go(state, Phase.DONE, t, "operator disarm"), [Command(CommandKind.DISARM)]
    if obs.operator == Operator.ABORT and ph not in (Phase.ABORT, Phase.TOUCHDOWN):
        return _go(state, Phase.ABORT, t, "operator abort"), [Command(CommandKind.MODE, "LAND")]
    if obs.operator == Operator.HOLD and ph in (Phase.TAKEOFF, Phase.CLIMB, Phase.HOVER, Phase.LAND):
        return (_go(state, Phase.HOLD, t, "operator hold", resume=None),
                [Command(CommandKind.MODE, "ALT_HOLD"), Command(CommandKind.THROTTLE, p.centre_throttle_us)])
    if obs.operator == Operator.LAND and ph in (Phase.TAKEOFF, Phase.CLIMB, Phase.HOVER, Phase.HOLD):
        return _go(state, Phase.LAND, t, "operator land"), [Command(CommandKind.MODE, FLIGHT_MODE),
                                                            Command(CommandKind.FLOW, Law.LAND)]
    telemetry_ok = (obs.connected and obs.synced and obs.attitude_age_s < p.telemetry_timeout_s
                    and obs.sonar_age_s < p.telemetry_timeout_s)

    if ph == Phase.CONNECT:
        if obs.connected:
            return _go(state, Phase.WAIT_TELEMETRY, t, "heartbeat"), cmds
    elif ph == Phase.WAIT_TELEMETRY:
        if telemetry_ok:
            return _go(state, Phase.ARM, t, "telemetry healthy"), [Command(CommandKind.MODE, "ALT_HOLD"),
                                                                   Command(CommandKind.THROTTLE, 1100)]
    elif ph == Phase.ARM:
        if obs.armed:
            return _go(state, Phase.TAKEOFF, t, "armed"), [Command(CommandKind.THROTTLE, p.takeoff_throttle_us)]
        if t - state.last_arm_try_s >= p.arm_retry_s:
            return replace(state, last_arm_try_s=t), [Command(CommandKind.MODE, "ALT_HOLD"), Command(CommandKind.ARM)]
    elif ph == Phase.TAKEOFF:
        # Off the deck on the vehicle's sonar altitude hold (a camera 15 cm
        # from the deck cannot track it), then flow control as soon as it can.
        if obs.sonar_m >= p.climb_start_m and obs.flow_valid:
            return (_go(state, Phase.CLIMB, t, f"sonar {obs.sonar_m:.2f} m, flow valid"),
                    [Command(CommandKind.THROTTLE, p.centre_throttle_us), Command(CommandKind.MODE, FLIGHT_MODE),
                     Command(CommandKind.FLOW, Law.CLIMB)])
        if obs.sonar_m >= p.takeoff_height_m:
            return (_go(state, Phase.HOVER, t, f"sonar {obs.sonar_m:.2f} m (no flow on the way)"),
                    [Command(CommandKind.THROTTLE, p.centre_throttle_us), Command(CommandKind.MODE, FLIGHT_MODE),
                     Command(CommandKind.FLOW, Law.HOVER)])
        return state, [Command(CommandKind.THROTTLE, p.takeoff_throttle_us)]
    elif ph in (Phase.CLIMB, Phase.HOVER, Phase.LAND):
        # Contact first: this close, the camera loses the deck.
        if ph == Phase.LAND:
            state = _count_contact(state, obs, p)
            why = _contact(state, obs, p)
            if why:
                # An impact is its own proof; otherwise the sonar must go on
                # reading the deck while the vehicle sinks (fresh readings).
                confirmed = t if state.impact else None
                return (_go(state, Phase.TOUCHDOWN, t, why, touchdown_since_s=t,
                            confirmed_s=confirmed, invalid_since_s=None, contact_readings=0,
                            recent_low=()),
                        [Command(CommandKind.SPOOL_DOWN, confirmed)])
        if not obs.flow_valid:
            since = state.invalid_since_s if state.invalid_since_s is not None else t
            if t - since < p.invalid_flow_hold_s:   # a dropped frame or two: ride it out
                return replace(state, invalid_since_s=since), cmds
            blind_s = p.land_sonar_max_s if math.isfinite(obs.sonar_rate_m_s) else p.land_blind_max_s
            if ph == Phase.LAND and obs.sonar_m < p.land_blind_height_m and t - since < blind_s:
                # the last metres: descend on
                return replace(state, invalid_since_s=since), cmds
            return (_go(state, Phase.HOLD, t, "flow invalid: level on the sonar", resume=ph,
                        invalid_since_s=since, valid_run=0),
                    [Command(CommandKind.MODE, "ALT_HOLD"), Command(CommandKind.THROTTLE, p.centre_throttle_us)])
        if state.invalid_since_s is not None:
            state = replace(state, invalid_since_s=None)
        if not obs.armed:
            return _go(state, Phase.TOUCHDOWN, t, "vehicle disarmed itself"), cmds
        if ph == Phase.CLIMB:
            if obs.sonar_m >= p.takeoff_height_m - p.climb_done_m:
                return _go(state, Phase.HOVER, t, f"sonar {obs.sonar_m:.2f} m"), [Command(CommandKind.FLOW, Law.HOVER)]
            return state, cmds
        if ph == Phase.HOVER and p.mission == "land" and t - state.since_s >= p.hover_s:
            return _go(state, Phase.LAND, t, "hover done"), [Command(CommandKind.FLOW, Law.LAND)]
    elif ph == Phase.HOLD:
        run = state.valid_run + 1 if obs.flow_valid else 0
        if state.resume is not None and run >= p.resume_valid_frames:
            return (_go(state, state.resume, t, f"flow valid again x{run}", resume=None,
                        invalid_since_s=None, valid_run=0),
                    [Command(CommandKind.MODE, FLIGHT_MODE),
                     Command(CommandKind.FLOW, RESUME_LAW.get(state.resume, Law.HOVER))])
        if run != state.valid_run:
            state = replace(state, valid_run=run)
        if (state.invalid_since_s is not None
                and t - state.invalid_since_s >= p.invalid_flow_land_s):
            return _go(state, Phase.ABORT, t, "flow invalid too long: LAND"), [Command(CommandKind.MODE, "LAND")]
    elif ph == Phase.ABORT:
        if not obs.armed:
            return _go(state, Phase.DONE, t, "landed and disarmed"), cmds
    elif ph == Phase.TOUCHDOWN:
        # Sink gently (settle_thrust) until the contact is confirmed -- by the
        # impact that started it, or by the sonar staying at the deck --, then
        # spool down, pressing the gear onto the (moving) deck, and disarm.
        # A reading well above the deck, or no confirmation in time, means it
        # was not a landing: descend again.
        if not obs.armed:
            return _go(state, Phase.DONE, t, "disarmed"), cmds
        if state.touchdown_since_s is None:        # the vehicle disarmed itself
            return state, [Command(CommandKind.DISARM)]
        state = _count_contact(state, obs, p)
        if obs.sonar_m > p.touchdown_height_m + p.touchdown_release_m or (
                state.confirmed_s is None and t - state.touchdown_since_s > p.confirm_timeout_s):
            return (_go(state, Phase.LAND, t, f"no contact: sonar {obs.sonar_m:.2f} m",
                        touchdown_since_s=None, confirmed_s=None, contact_readings=0,
                        still_frames=0), [Command(CommandKind.FLOW, Law.LAND)])
        if state.confirmed_s is None and sum(state.recent_low) >= p.confirm_readings:
            state = replace(state, confirmed_s=t, log=_logged(
                state.log, f"{t:7.2f} TOUCHDOWN: confirmed, sonar {sum(state.recent_low)} of "
                           f"{len(state.recent_low)}"))
        if state.confirmed_s is not None and t - state.confirmed_s >= p.touchdown_hold_s:
            return state, [Command(CommandKind.DISARM)]
        return state, [Command(CommandKind.SPOOL_DOWN, state.confirmed_s)]
    return state, cmds
