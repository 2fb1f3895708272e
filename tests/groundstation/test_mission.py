"""The mission state machine driven through its phases by observations."""
import dataclasses

import pytest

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
           Observation(2.0, **GOOD, armed=True, sonar_m=0.35),           # off the deck, no flow yet
           Observation(2.2, **GOOD, armed=True, sonar_m=0.4, flow_valid=True),   # flow takes over
           Observation(3.5, **GOOD, armed=True, sonar_m=0.8, flow_valid=True),   # climbing
           Observation(4.0, **GOOD, armed=True, sonar_m=0.96, flow_valid=True),  # there
           Observation(9.1, **GOOD, armed=True, sonar_m=1.0, flow_valid=True),   # hover done
           Observation(11.9, **GOOD, armed=True, sonar_m=0.18, sonar_t_s=11.9, flow_valid=True,
                       w_z=0.1),                                          # closing at w*
           Observation(12.0, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=12.0, flow_valid=True,
                       w_z=0.03),
           Observation(12.04, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=12.0, flow_valid=True,
                       w_z=0.01),
           Observation(12.08, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=12.05, flow_valid=True,
                       w_z=0.0),                                          # 3rd still frame
           Observation(12.15, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=12.15),  # sinking
           Observation(12.2, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=12.2),
           Observation(12.25, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=12.25),
           Observation(12.3, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=12.3),   # 4th: confirmed
           Observation(13.05, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=13.05),  # spooled down
           Observation(13.1, **GOOD, armed=False, sonar_m=0.15)]
    state, out = run(seq)
    phases = [ph for ph, _ in out]
    assert phases == [Phase.CONNECT, Phase.WAIT_TELEMETRY, Phase.ARM, Phase.ARM, Phase.TAKEOFF,
                      Phase.TAKEOFF, Phase.CLIMB, Phase.CLIMB, Phase.HOVER, Phase.LAND,
                      Phase.LAND, Phase.LAND, Phase.LAND, Phase.TOUCHDOWN] + \
        [Phase.TOUCHDOWN] * 5 + [Phase.DONE]
    assert ("arm", None) in out[3][1]
    assert ("throttle", P.takeoff_throttle_us) in out[5][1]          # ALT_HOLD climb stick
    assert ("mode", "GUIDED_NOGPS") in out[6][1] and ("flow", "climb") in out[6][1]
    assert out[7][1] == []
    assert out[8][1] == [("flow", "hover")]
    assert ("flow", "land") in out[9][1]
    assert out[13][1] == [("spool_down", None)]     # contact, unconfirmed: sink gently
    assert [c for _, c in out[14:17]] == [[("spool_down", None)]] * 3   # 3 new readings
    assert out[17][1] == [("spool_down", 12.3)]     # the fourth confirms: spool down from here
    assert ("disarm", None) in out[18][1]           # 0.7 s after confirmation


def test_a_rising_deck_hitting_the_gear_is_contact_at_once():
    """The closing speed stopping in one frame at the sonar's minimum is an
    impact; the same w_z high in the air, or dropping slowly, is not."""
    state = MissionState(phase=Phase.LAND, last_w_z=0.62)
    hit, cmds = step(state, Observation(1.0, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=1.0,
                                        flow_valid=True, w_z=0.07), P)
    assert hit.phase == Phase.TOUCHDOWN and [(c.kind, c.value) for c in cmds] == [("spool_down", 1.0)]
    noisy, _ = step(state, Observation(1.0, **GOOD, armed=True, sonar_m=0.18, sonar_t_s=1.0,
                                       flow_valid=True, w_z=0.07), P)
    assert noisy.phase == Phase.TOUCHDOWN                 # the sonar read an inch high
    high, _ = step(state, Observation(1.0, **GOOD, armed=True, sonar_m=0.5, sonar_t_s=1.0,
                                      flow_valid=True, w_z=0.07), P)
    assert high.phase == Phase.LAND
    slow, _ = step(MissionState(phase=Phase.LAND, last_w_z=0.2), Observation(
        1.0, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=1.0, flow_valid=True, w_z=0.12), P)
    assert slow.phase == Phase.LAND


def test_a_closing_speed_turning_at_the_deck_is_contact():
    """A rising deck slowing at its crest under gear that met it at the same speed: w_z
    falls smoothly through zero (no impact, never still for three frames) as the deck
    turns away (land_sine, seed 0, flew off it 0.13 m).  A turn at the sonar's minimum is
    contact, unconfirmed; the same turn an inch up, or a flicker about zero, is not."""
    trace = [(0.15, 0.218), (0.18, 0.14), (0.20, 0.051), (0.15, -0.034)]   # the flight's frames
    state = MissionState(phase=Phase.LAND)
    for k, (sonar, w_z) in enumerate(trace):
        state, cmds = step(state, Observation(1.0 + 0.04 * k, **GOOD, armed=True, sonar_m=sonar,
                                              sonar_t_s=1.0 + 0.05 * k, flow_valid=True,
                                              w_z=w_z), P)
        assert (state.phase == Phase.TOUCHDOWN) == (k == 3), k
    assert [(c.kind, c.value) for c in cmds] == [("spool_down", None)]
    for sonar, last, w_z in ((0.20, 0.051, -0.034),      # an inch above the minimum
                             (0.15, 0.01, -0.01),        # noise about zero, tracking
                             (0.15, 0.051, 0.01)):       # slowing, not turned
        state, _ = step(MissionState(phase=Phase.LAND, last_w_z=last), Observation(
            1.0, **GOOD, armed=True, sonar_m=sonar, sonar_t_s=1.0, flow_valid=True, w_z=w_z), P)
        assert state.phase == Phase.LAND, (sonar, last, w_z)


def test_a_drop_across_invalid_frames_is_no_impact():
    """Over a gap in the flow the deck may fall away (w_z goes negative) without any
    contact: the same drop as an impact, with an invalid frame between, is not one."""
    state = MissionState(phase=Phase.LAND, last_w_z=0.27)
    state, _ = step(state, Observation(1.0, **GOOD, armed=True, sonar_m=0.18, sonar_t_s=1.0,
                                       flow_valid=False), P)
    state, _ = step(state, Observation(1.04, **GOOD, armed=True, sonar_m=0.18, sonar_t_s=1.0,
                                       flow_valid=True, w_z=-0.26), P)
    assert state.phase == Phase.LAND and not state.impact
    state, _ = step(state, Observation(1.08, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=1.05,
                                       flow_valid=True, w_z=-0.6), P)
    assert state.phase == Phase.LAND and not state.impact      # receding faster: no closing
    state, _ = step(state, Observation(1.12, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=1.05,
                                       flow_valid=True, w_z=0.35), P)
    state, _ = step(state, Observation(1.16, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=1.1,
                                       flow_valid=True, w_z=0.02), P)
    assert state.phase == Phase.TOUCHDOWN and state.impact     # closing, then stopped: it is


def test_still_flow_over_one_low_sonar_reading_is_not_contact():
    """Tracking a falling deck 3 cm above it looks still; one noisy low reading
    seen over three frames must not pass for the deck."""
    state = MissionState(phase=Phase.LAND)
    for k in range(4):
        state, _ = step(state, Observation(1.0 + 0.04 * k, **GOOD, armed=True, sonar_m=0.15,
                                           sonar_t_s=1.0, flow_valid=True, w_z=0.0), P)
    assert state.phase == Phase.LAND and state.still_frames == 4
    state, _ = step(state, Observation(1.2, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=1.05,
                                       flow_valid=True, w_z=0.0), P)
    assert state.phase == Phase.TOUCHDOWN                 # a second reading agrees


def test_touchdown_that_was_not_one_goes_back_to_landing():
    down = MissionState(phase=Phase.LAND, contact_readings=P.contact_readings - 1)
    noisy, _ = step(MissionState(phase=Phase.LAND, contact_readings=1), Observation(
        0.9, **GOOD, armed=True, sonar_m=0.20, sonar_t_s=0.9, flow_valid=True), P)
    assert noisy.phase == Phase.LAND and noisy.contact_readings == 0   # the run is broken
    down, cmds = step(down, Observation(
        1.0, **GOOD, armed=True, sonar_m=0.15, sonar_t_s=1.0, flow_valid=False), P)  # no flow here
    assert down.phase == Phase.TOUCHDOWN and [c.kind for c in cmds] == ["spool_down"]
    same, cmds = step(down, Observation(1.2, **GOOD, armed=True, sonar_m=0.18), P)
    assert same.phase == Phase.TOUCHDOWN and [c.kind for c in cmds] == ["spool_down"]
    up, cmds = step(down, Observation(1.3, **GOOD, armed=True, sonar_m=0.30), P)  # thrown off
    assert up.phase == Phase.LAND and [(c.kind, c.value) for c in cmds] == [("flow", "land")]


def test_takeoff_without_flow_goes_to_hover_at_height():
    state, cmds = step(MissionState(phase=Phase.TAKEOFF), Observation(
        3.0, **GOOD, armed=True, sonar_m=1.01, flow_valid=False), P)
    assert state.phase == Phase.HOVER and ("flow", "hover") in [(c.kind, c.value) for c in cmds]
    # and invalid flow while climbing holds on the sonar, resuming the climb
    held, cmds = step(MissionState(phase=Phase.CLIMB, invalid_since_s=0.0), Observation(
        1.0, **GOOD, armed=True, sonar_m=0.6, flow_valid=False), P)
    assert held.phase == Phase.HOLD and held.resume == Phase.CLIMB
    back = _valid_frames(held, 1.5, P.resume_valid_frames, sonar_m=0.6)
    assert back[-1][0].phase == Phase.CLIMB and ("flow", "climb") in back[-1][1]


def _valid_frames(state, t0, n, sonar_m=1.0, mode=""):
    """``n`` frames of valid flow 40 ms apart: [(state, [(kind, value), ...]), ...]."""
    out = []
    for i in range(n):
        state, cmds = step(state, Observation(t0 + 0.04 * i, **GOOD, armed=True, sonar_m=sonar_m,
                                              flow_valid=True, mode=mode), P)
        out.append((state, [(c.kind, c.value) for c in cmds]))
    return out


def test_one_good_frame_amid_bad_ones_does_not_flip_hold_back():
    """The issue-12 flapping case: with resume_valid_frames = 3, flow valid one frame in
    two does not toggle HOVER <-> HOLD at frame rate; HOLD stays until a run of valid
    frames (the default, 1, hands back at the first)."""
    p3 = dataclasses.replace(P, resume_valid_frames=3)
    state = MissionState(phase=Phase.HOLD, since_s=0.0, resume=Phase.HOVER, invalid_since_s=0.0)
    phases = []
    for k in range(40):                       # 1.6 s, valid on every other frame
        state, _ = step(state, Observation(0.04 * k, **GOOD, armed=True, sonar_m=1.0,
                                           flow_valid=k % 2 == 0), p3)
        phases.append(state.phase)
    assert set(phases) == {Phase.HOLD}
    for k in range(3):                        # then three good frames in a row hand back
        state, _ = step(state, Observation(2.0 + 0.04 * k, **GOOD, armed=True, sonar_m=1.0,
                                           flow_valid=True), p3)
    assert state.phase == Phase.HOVER


def test_the_vehicle_leaving_guided_by_itself_is_not_fought():
    """A failsafe's mode change (setpoint timeout -> ALT_HOLD, GCS lost -> LAND), seen
    on the heartbeat once GUIDED_NOGPS had been, stops the flow law; it never asks
    for GUIDED_NOGPS again by itself."""
    hover = MissionState(phase=Phase.HOVER, since_s=0.0)
    # The heartbeat still shows the take-off's ALT_HOLD before it shows GUIDED: not a change.
    state = _valid_frames(hover, 0.0, 3, mode="ALT_HOLD")[-1][0]
    assert state.phase == Phase.HOVER
    state = _valid_frames(state, 0.2, 2, mode="GUIDED_NOGPS")[-1][0]
    assert state.phase == Phase.HOVER and state.guided_seen
    held = _valid_frames(state, 0.3, 1, mode="ALT_HOLD")[-1]
    assert held[0].phase == Phase.HOLD and held[1] == [("throttle", P.centre_throttle_us)]
    later = _valid_frames(held[0], 0.4, 50, mode="ALT_HOLD")      # flow fine, 2 s on
    assert {st.phase for st, _ in later} == {Phase.HOLD}
    assert not any(k == "mode" for _, cmds in later for k, _ in cmds)
    assert any("by itself" in line for line in later[-1][0].log)
    landing = _valid_frames(state, 0.3, 1, mode="LAND")[-1]
    assert landing[0].phase == Phase.ABORT and landing[1] == []
    # The operator's land takes it back to the flow landing.
    state, cmds = step(held[0], Observation(3.0, **GOOD, armed=True, sonar_m=1.0, flow_valid=True,
                                            mode="ALT_HOLD", operator="land"), P)
    assert state.phase == Phase.LAND and ("mode", "GUIDED_NOGPS") in [(c.kind, c.value) for c in cmds]


def test_invalid_flow_holds_then_lands_or_resumes():
    base = MissionState(phase=Phase.HOVER, since_s=0.0)
    state, cmds = step(base, Observation(0.9, **GOOD, armed=True, sonar_m=1.0, flow_valid=False), P)
    assert state.phase == Phase.HOVER and cmds == []       # one bad frame is ridden out
    state, cmds = step(state, Observation(1.05, **GOOD, armed=True, sonar_m=1.0, flow_valid=False), P)
    assert state.phase == Phase.HOLD and ("mode", "ALT_HOLD") in [(c.kind, c.value) for c in cmds]
    steps = _valid_frames(state, 2.0, P.resume_valid_frames)
    assert [st.phase for st, _ in steps[:-1]] == [Phase.HOLD] * (P.resume_valid_frames - 1)
    assert steps[-1][0].phase == Phase.HOVER and ("flow", "hover") in steps[-1][1]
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


def test_an_unconfirmed_contact_times_out_back_to_landing():
    touch = MissionState(phase=Phase.TOUCHDOWN, touchdown_since_s=0.0, since_s=0.0)
    still, cmds = step(touch, Observation(1.0, **GOOD, armed=True, sonar_m=0.18, sonar_t_s=1.0), P)
    assert still.phase == Phase.TOUCHDOWN and cmds[0].value is None      # sinking, unconfirmed
    late, cmds = step(still, Observation(P.confirm_timeout_s + 0.1, **GOOD, armed=True,
                                         sonar_m=0.18, sonar_t_s=1.6), P)
    assert late.phase == Phase.LAND and [(c.kind, c.value) for c in cmds] == [("flow", "land")]


def test_near_the_deck_a_loss_of_flow_is_flown_on_the_sonar():
    """LAND below land_blind_height_m: invalid flow does not HOLD (the camera may lose a
    plain floor tile this close).  With the sonar's rate known the bridge's vertical flow
    is measured and the descent goes on for land_sonar_max_s; without it, only for
    land_blind_max_s (the last flow rescaled, open loop); above that height, HOLD."""
    landing = MissionState(phase=Phase.LAND, since_s=0.0)

    def fly(sonar_m, rate, seconds):
        state, phases = landing, []
        for k in range(int(seconds * 25)):
            state, _ = step(state, Observation(1.0 + 0.04 * k, **GOOD, armed=True,
                                               sonar_m=sonar_m, sonar_rate_m_s=rate,
                                               sonar_t_s=0.05 * k, flow_valid=False), P)
            phases.append((1.0 + 0.04 * k, state.phase))
        return phases

    on_sonar = fly(0.5, -0.04, P.land_sonar_max_s - 0.5)
    assert {ph for _, ph in on_sonar} == {Phase.LAND}
    open_loop = fly(0.5, float("nan"), P.land_blind_max_s + 0.5)
    first_hold = next(t for t, ph in open_loop if ph == Phase.HOLD)
    assert abs(first_hold - 1.0 - P.land_blind_max_s) <= 0.05
    high = fly(P.land_blind_height_m + 0.1, -0.04, 1.0)
    assert high[-1][1] == Phase.HOLD


def test_a_contact_on_a_noisy_sonar_is_confirmed_by_most_readings_not_a_run():
    """Sitting on the deck the EZ0's inch of noise reads 7 in one time in three: 4 of the
    last 6 readings at the deck confirm the contact, a run of 4 is not needed; 3 of 6 do not."""
    def touchdown(lows):
        state = MissionState(phase=Phase.TOUCHDOWN, touchdown_since_s=0.0)
        for k, low in enumerate(lows):
            state, _ = step(state, Observation(0.05 * (k + 1), **GOOD, armed=True,
                                               sonar_m=0.15 if low else 0.18,
                                               sonar_t_s=0.05 * (k + 1)), P)
        return state
    assert touchdown([1, 0, 1, 1, 0, 1]).confirmed_s is not None
    assert touchdown([1, 0, 1, 0, 0, 1, 0, 1]).confirmed_s is None
    with pytest.raises(ValueError, match="confirm_window"):
        MissionParams(confirm_window=3)
