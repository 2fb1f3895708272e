"""Fuzzing the firmware's MAVLink endpoint (issue 11).

Every message type the endpoint handles is built with generated field values
-- NaN, +-inf, float32 extremes, negative, huge, denormal, non-integral where
an integer is meant, random bytes in names, bools where ints go (all the
codec lets through) -- packed by the real codec, and fed to the endpoint of
an in-process SITL one tick's budget at a time.  Invariants, per tick, in
simulated time (tick counts, never the wall clock):

* the loop lives: every tick runs, no handler raised (``faults`` stays empty:
  a fault would be contained, but it would mean a field that was not checked);
* the work per tick stays within the endpoint's budget (cost units handled,
  bytes parsed) and the backlog stays bounded;
* the vehicle stays sane: estimate finite and unit, desired lean within ANGLE_MAX.

Default: >= 10^5 messages from a seeded numpy generator in bulk (a few
seconds), plus a hypothesis-driven run that lets hypothesis pick the floats.
``FLOWLAND_FUZZ_CASES=10000000`` makes the nightly size.
"""
import math
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware_sim import configs
from firmware_sim.firmware import endpoint as ep_mod
from firmware_sim.firmware import param_table
from firmware_sim.firmware.endpoint import Endpoint
from firmware_sim.firmware.param_table import ParamStore
from firmware_sim.firmware.safety import tilt_rad
from firmware_sim.sitl import PilotInput, Sitl
from flightmath.mavlink_codec import make_codec, mavlink as M

CASES = int(os.environ.get("FLOWLAND_FUZZ_CASES", "100000"))
F32_MAX = float(np.finfo(np.float32).max)
SPECIAL_FLOATS = np.array([math.nan, math.inf, -math.inf, F32_MAX, -F32_MAX, 0.0, -0.0, 1e-45, 1.0,
                           -1.0, 0.5, 21196.0, 65535.0, 2.0**24, 2.0**31, -2.0**31, 1e9, 2.5, 176.0,
                           float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 20.0, 9.0])
COMMANDS = np.array([M.MAV_CMD_COMPONENT_ARM_DISARM, M.MAV_CMD_DO_SET_MODE,
                     M.MAV_CMD_SET_MESSAGE_INTERVAL, M.MAV_CMD_REQUEST_MESSAGE])
NAMES = [n.encode() for n in param_table.NAMES]


class Floats:
    """float32-packable values in bulk: specials, small integers, wide normals."""

    def __init__(self, rng, n=1 << 16):
        kind = rng.integers(0, 3, n)
        special = SPECIAL_FLOATS[rng.integers(0, len(SPECIAL_FLOATS), n)]
        small = rng.integers(-5, 300, n).astype(float)
        wide = rng.normal(size=n) * 10.0 ** rng.integers(-6, 37, n)
        self.v = np.where(kind == 0, special, np.where(kind == 1, small, wide)).tolist()
        self.i = 0

    def __call__(self, k=1):
        if self.i + k > len(self.v):
            self.i = 0
        out = self.v[self.i:self.i + k]
        self.i += k
        return out


def _int(rng, bits, signed=False):
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    r = rng.random()
    if r < 0.3:
        return int(rng.choice([lo, hi, 0, 1, hi - 1, lo + 1]))
    if r < 0.35:
        return bool(rng.integers(0, 2))          # a bool where an int goes: the codec packs it
    return int(rng.integers(lo, hi, endpoint=True))


def _target(rng):
    r = rng.random()
    return 1 if r < 0.85 else (0 if r < 0.95 else int(rng.integers(0, 256)))


def _name(rng):
    if rng.random() < 0.7:
        return NAMES[int(rng.integers(0, len(NAMES)))]
    return rng.integers(0, 256, int(rng.integers(0, 17)), dtype=np.uint8).tobytes()


def _quaternion(rng, f):
    if rng.random() < 0.5:
        q = rng.normal(size=4)
        return [float(v) for v in q / np.linalg.norm(q)]
    return f(4)


BUILDERS = {
    "HEARTBEAT": lambda rng, f: M.MAVLink_heartbeat_message(
        M.MAV_TYPE_GCS if rng.random() < 0.5 else _int(rng, 8), _int(rng, 8), _int(rng, 8),
        _int(rng, 32), _int(rng, 8), _int(rng, 8)),
    "TIMESYNC": lambda rng, f: M.MAVLink_timesync_message(
        0 if rng.random() < 0.5 else _int(rng, 64, True), _int(rng, 64, True)),
    "COMMAND_LONG": lambda rng, f: M.MAVLink_command_long_message(
        _target(rng), _int(rng, 8), int(rng.choice(COMMANDS)) if rng.random() < 0.8 else _int(rng, 16),
        _int(rng, 8), *f(7)),
    "SET_MODE": lambda rng, f: M.MAVLink_set_mode_message(_target(rng), _int(rng, 8), _int(rng, 32)),
    "REQUEST_DATA_STREAM": lambda rng, f: M.MAVLink_request_data_stream_message(
        _target(rng), _int(rng, 8), _int(rng, 8), _int(rng, 16), _int(rng, 8)),
    "SET_ATTITUDE_TARGET": lambda rng, f: M.MAVLink_set_attitude_target_message(
        _int(rng, 32), _target(rng), _int(rng, 8), _int(rng, 8), _quaternion(rng, f), *f(3),
        float(rng.random()) if rng.random() < 0.5 else f()[0]),
    "RC_CHANNELS_OVERRIDE": lambda rng, f: M.MAVLink_rc_channels_override_message(
        _target(rng), _int(rng, 8), *[int(rng.integers(900, 2100)) if rng.random() < 0.5
                                      else _int(rng, 16) for _ in range(18)]),
    "PARAM_REQUEST_LIST": lambda rng, f: M.MAVLink_param_request_list_message(_target(rng), _int(rng, 8)),
    "PARAM_REQUEST_READ": lambda rng, f: M.MAVLink_param_request_read_message(
        _target(rng), _int(rng, 8), _name(rng), -1 if rng.random() < 0.3 else _int(rng, 16, True)),
    "PARAM_SET": lambda rng, f: M.MAVLink_param_set_message(
        _target(rng), _int(rng, 8), _name(rng), f()[0], _int(rng, 8)),
}


class Rig:
    """An in-process SITL with its endpoint, and a ground-station codec."""

    def __init__(self, seed=0):
        vehicle, fw, world, sensors = (configs.load_vehicle(), configs.load_firmware(),
                                       configs.load_world(), configs.load_sensors())
        self.sitl = Sitl(vehicle, fw, world, sensors, seed=seed)
        self.ep = Endpoint(self.sitl.firmware, ParamStore.open(fw, None))
        self.sitl.attach_endpoint(self.ep)
        self.gcs = make_codec(255, 190)
        self.pilot = PilotInput(mode_switch=-1.0)
        self.worst_cost = 0

    def tick(self, data: bytes) -> None:
        fw, c = self.sitl.firmware, self.ep.counters
        k, cost = fw.tick_count, c["rx_handled_cost"]
        self.sitl.step(self.pilot, data)
        assert fw.tick_count == k + 1
        spent = c["rx_handled_cost"] - cost
        self.worst_cost = max(self.worst_cost, spent)
        assert spent <= ep_mod.RX_BUDGET_PER_TICK + max(ep_mod.RX_COST.values()) - 1
        assert sum(self.ep.rx_backlog) <= ep_mod.RX_BYTES_BUFFERED + ep_mod.RX_QUEUE_LEN
        assert not self.ep.faults, (dict(self.ep.faults), self.ep.last_fault)
        q = fw.status.q
        assert np.all(np.isfinite(q)) and abs(np.linalg.norm(q) - 1.0) < 1e-6
        assert tilt_rad(fw.status.q_desired) <= math.radians(fw.params.safety.angle_max_deg) + 1e-9

    def still_answers(self) -> None:
        while sum(self.ep.rx_backlog):
            self.tick(b"")
        before = self.ep.counters["tx_packets"]
        self.tick(bytes(M.MAVLink_command_long_message(
            1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0, M.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0
        ).pack(self.gcs)))
        assert self.ep.counters["tx_packets"] >= before + 2


def test_every_handled_type_has_a_fuzz_builder():
    assert set(Rig().ep.handled_types) == set(BUILDERS)


@pytest.mark.slow
def test_fuzz_every_handled_message_type_through_the_codec():
    rig = Rig(seed=11)
    rng = np.random.default_rng(20261217)
    floats = Floats(rng)
    kinds = list(BUILDERS)
    start = rig.ep.counters["rx_handled"]
    per_kind = dict.fromkeys(kinds, 0)
    sent = 0
    while rig.ep.counters["rx_handled"] - start < CASES:
        # One tick's worth: the budget in cost units, under the byte budget.
        blob, cost = bytearray(), 0
        while cost < ep_mod.RX_BUDGET_PER_TICK:
            kind = kinds[int(rng.integers(0, len(kinds)))]
            packet = rig.gcs.encode(BUILDERS[kind](rng, floats))
            if len(blob) + len(packet) > ep_mod.RX_BYTES_PER_TICK:
                break
            blob += packet
            cost += ep_mod.RX_COST.get(kind, 1)
            per_kind[kind] += 1
            sent += 1
        rig.tick(bytes(blob))
    rig.still_answers()
    handled = rig.ep.counters["rx_handled"] - start
    wrong_target = rig.ep.counters["rx_wrong_target"]
    # Everything sent was parsed, and handled unless addressed elsewhere.
    assert handled + wrong_target >= sent
    assert rig.ep.counters["rx_queue_dropped"] == 0 and rig.ep.counters["rx_bytes_dropped"] == 0
    assert min(per_kind.values()) >= sent // (2 * len(kinds))
    assert handled >= CASES
    print(f"fuzz: {handled} messages handled over {rig.sitl.firmware.tick_count} ticks, "
          f"worst tick {rig.worst_cost} cost units, per type {per_kind}")


_f32 = st.floats(width=32, allow_nan=True, allow_infinity=True)


@st.composite
def _messages(draw):
    """A batch of one tick's messages, with hypothesis choosing the floats."""
    out = []
    for _ in range(draw(st.integers(1, 20))):
        kind = draw(st.sampled_from(sorted(BUILDERS)))
        if kind == "COMMAND_LONG":
            out.append(M.MAVLink_command_long_message(
                1, 1, draw(st.sampled_from([int(c) for c in COMMANDS])), 0, *[draw(_f32) for _ in range(7)]))
        elif kind == "SET_ATTITUDE_TARGET":
            out.append(M.MAVLink_set_attitude_target_message(
                0, 1, 1, draw(st.integers(0, 255)), [draw(_f32) for _ in range(4)],
                draw(_f32), draw(_f32), draw(_f32), draw(_f32)))
        elif kind == "PARAM_SET":
            out.append(M.MAVLink_param_set_message(1, 1, draw(st.sampled_from(NAMES)), draw(_f32),
                                                   draw(st.integers(0, 255))))
        else:
            out.append(BUILDERS[kind](np.random.default_rng(draw(st.integers(0, 2**32 - 1))),
                                      lambda k=1: [draw(_f32) for _ in range(k)]))
    return out


_hyp_rig = None


@pytest.mark.slow
@settings(max_examples=300, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(_messages())
def test_fuzz_with_hypothesis_floats(messages):
    global _hyp_rig
    if _hyp_rig is None:
        _hyp_rig = Rig(seed=5)
    rig = _hyp_rig
    rig.tick(b"".join(rig.gcs.encode(m) for m in messages))
    rig.tick(b"")
    assert not rig.ep.faults
