"""The mission state machine driven through its phases by observations."""
from groundstation.mission import MissionParams, MissionState, Observation, Phase, step

P = MissionParams(hover_s=5.0)
GOOD = dict(connected=True, synced=True, attitude_age_s=0.02, sonar_age_s=0.05)


def run(obs_list, state=MissionState()):
    out = []
    for obs in obs_list:
        state, cmds = step(state, obs, P)
        out.append((state.phase, [(c.kind, c.value) for c in cmds]))
    return state, out


def test_nominal_land_mission():
    seq = [Observation(0.0, connected=False),
           Observation(0.1, connected=True),
           Observation(0.2, **GOOD, sonar_m=0.15),
           Observation(0.3, **GOOD, sonar_m=0.15),                       # arm request
           Observation(1.0, **GOOD, armed=True, sonar_m=0.15),           # armed
           Observation(2.0, **GOOD, armed=True, sonar_m=0.6),            # climbing
           Observation(3.0, **GOOD, armed=True, sonar_m=1.02, flow_valid=True),
           Observation(8.1, **GOOD, armed=True, sonar_m=1.0, flow_valid=True),   # hover done
           Observation(12.0, **GOOD, armed=True, sonar_m=0.2, flow_valid=True),
           Observation(12.6, **GOOD, armed=True, sonar_m=0.2, flow_valid=True),  # on the deck
           Observation(12.7, **GOOD, armed=False, sonar_m=0.15)]
    state, out = run(seq)
    phases = [ph for ph, _ in out]
    assert phases == [Phase.CONNECT, Phase.WAIT_TELEMETRY, Phase.ARM, Phase.ARM, Phase.TAKEOFF,
                      Phase.TAKEOFF, Phase.HOVER, Phase.LAND, Phase.LAND, Phase.TOUCHDOWN, Phase.DONE]
    assert ("arm", None) in out[3][1]
    assert ("mode", "GUIDED_NOGPS") in out[6][1] and ("flow", "hover") in out[6][1]
    assert ("flow", "land") in out[7][1]
    assert ("disarm", None) in out[9][1]


def test_invalid_flow_holds_then_lands_or_resumes():
    base = MissionState(phase=Phase.HOVER, since_s=0.0)
    state, cmds = step(base, Observation(0.9, **GOOD, armed=True, sonar_m=1.0, flow_valid=False), P)
    assert state.phase == Phase.HOVER and cmds == []       # one bad frame is ridden out
    state, cmds = step(state, Observation(1.05, **GOOD, armed=True, sonar_m=1.0, flow_valid=False), P)
    assert state.phase == Phase.HOLD and ("mode", "ALT_HOLD") in [(c.kind, c.value) for c in cmds]
    resumed, cmds = step(state, Observation(2.0, **GOOD, armed=True, sonar_m=1.0, flow_valid=True), P)
    assert resumed.phase == Phase.HOVER and ("flow", "hover") in [(c.kind, c.value) for c in cmds]
    late, cmds = step(state, Observation(0.9 + P.invalid_flow_land_s, **GOOD, armed=True, sonar_m=1.0), P)
    assert late.phase == Phase.ABORT and [(c.kind, c.value) for c in cmds] == [("mode", "LAND")]


def test_operator_commands_at_any_moment():
    for phase in (Phase.TAKEOFF, Phase.HOVER, Phase.LAND):
        s = MissionState(phase=phase)
        held, cmds = step(s, Observation(1.0, **GOOD, armed=True, operator="hold"), P)
        assert held.phase == Phase.HOLD
        aborted, cmds = step(s, Observation(1.0, **GOOD, armed=True, operator="abort"), P)
        assert aborted.phase == Phase.ABORT and cmds[0].value == "LAND"
        done, cmds = step(s, Observation(1.0, **GOOD, armed=True, operator="disarm"), P)
        assert done.phase == Phase.DONE and cmds[0].kind == "disarm"
    s = MissionState(phase=Phase.HOVER)
    landing, cmds = step(s, Observation(1.0, **GOOD, armed=True, operator="land", flow_valid=True), P)
    assert landing.phase == Phase.LAND


def test_waits_for_healthy_telemetry():
    s = MissionState(phase=Phase.WAIT_TELEMETRY)
    stale, _ = step(s, Observation(1.0, connected=True, synced=True, attitude_age_s=2.0,
                                   sonar_age_s=0.05), P)
    assert stale.phase == Phase.WAIT_TELEMETRY
    unsynced, _ = step(s, Observation(1.0, connected=True, synced=False, attitude_age_s=0.01,
                                      sonar_age_s=0.05), P)
    assert unsynced.phase == Phase.WAIT_TELEMETRY
