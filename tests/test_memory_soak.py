"""Memory stays flat over a flight of any length (issue 18), in process.

Ground station: thousands of frames through the flight loop's per-frame
bookkeeping (observation, mission, commands, the flight log) with the real
:class:`VehicleClient` (reader thread, link statistics, TIMESYNC, attitude
buffer, latest messages) over a fake link whose vehicle answers on a stepped
clock.  The flow pipeline is a stub (its work per frame keeps nothing).

Emulator: thousands of 100 Hz ticks of the firmware with its MAVLink endpoint
and the latency log the emulator drains it with, taking 25 Hz setpoints in
GUIDED_NOGPS, TIMESYNC and stream requests.

Each runs past its rings' sizes (warm-up), then ``tracemalloc`` counts what
is still allocated after as many frames or ticks again: a record kept per
frame (the old flight log: ~0.36 kB a frame traced, ~0.5 MB here) fails
the bound by far.
"""
import gc
import tracemalloc
from types import SimpleNamespace

import numpy as np
import pytest

from firmware_sim import configs
from firmware_sim.firmware.endpoint import Endpoint
from firmware_sim.firmware.param_table import ParamStore
from firmware_sim.latency import LatencyLog
from firmware_sim.sitl import PilotInput, Sitl
from flightmath.mavlink_codec import make_codec, mavlink as M
from groundstation.control.flow_control import FlowGains
from groundstation.flight import FLIGHT_LOG_ROWS, FlightLog, FlightLoop
from groundstation.link.client import VehicleClient
from groundstation.mission import MissionParams
from tests.fake_vehicle import FakeLink, ScriptedSource, SteppedClock

RING = 300                   # the flight log's ring in the test (the default: FLIGHT_LOG_ROWS)
BOUND_BYTES = 64 * 1024      # still allocated after the second stretch, less what the first left


def _growth(run, warmup: int, n: int) -> int:
    """Bytes tracemalloc sees still allocated after ``n`` more steps past ``warmup``.

    Traced from the start: a ring filled before tracing began would count the
    rows it takes in and not the ones it lets go, so ``warmup`` must exceed
    every ring's size (and lets lazily built state and allocator caches settle)."""
    tracemalloc.start(1)
    try:
        run(warmup)
        gc.collect()        # what cycles hold (parsed messages) goes in collector passes: a sawtooth
        before = tracemalloc.get_traced_memory()[0]
        run(n)
        gc.collect()
        return tracemalloc.get_traced_memory()[0] - before
    finally:
        tracemalloc.stop()


class FakeVehicle:
    """Heartbeat 1 Hz, attitude 50 Hz, sonar 25 Hz, and TIMESYNC answers; vehicle time is host
    time + 100 s."""

    OFFSET_S = 100.0

    def __init__(self, link: FakeLink, clock: SteppedClock):
        self.link, self.clock = link, clock
        self.codec = make_codec(1, 1)
        self.gcs_parser = make_codec(1, 1)
        self.sent = 0
        self.k = 0

    def frame(self) -> None:
        t_v = self.clock() + self.OFFSET_S
        out = bytearray()
        if self.k % 25 == 0:
            out += self.codec.encode(M.MAVLink_heartbeat_message(
                M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 20, M.MAV_STATE_ACTIVE, 3))
        for dt in (-0.02, 0.0):
            out += self.codec.encode(M.MAVLink_attitude_quaternion_message(
                int(round((t_v + dt) * 1e3)), 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
        out += self.codec.encode(M.MAVLink_distance_sensor_message(
            int(t_v * 1e3), 20, 700, 100, 0, 0, 25, 0))
        for m in self.gcs_parser.parse_buffer(self.link.take_tx()) or []:
            if m.get_type() == "TIMESYNC" and m.tc1 == 0:
                out += self.codec.encode(M.MAVLink_timesync_message(int(t_v * 1e9), m.ts1))
        self.k += 1
        self.sent += len(out)
        self.link.rx.put(bytes(out))


class StubPipeline:
    def process(self, image, t_s, q):
        return SimpleNamespace(valid=False, reason="stub", t_s=t_s, w_ned=np.zeros(3))


@pytest.mark.slow
def test_ground_station_per_frame_bookkeeping_stops_growing():
    clock, link = SteppedClock(), FakeLink()
    vehicle_side = FakeVehicle(link, clock)
    # TIMESYNC at 10 Hz: its window of 128 samples fills in 13 s (320 frames) of the warm-up.
    client = VehicleClient(transport=link, clock=clock, ticker=False, timesync_hz=10.0)
    try:
        loop = FlightLoop(client, ScriptedSource(clock), StubPipeline(), configs.load_vehicle(), FlowGains(),
                          MissionParams(mission="hover"), lockstep=True, log_rows=RING)

        def run(n):
            for _ in range(n):
                clock.t += 0.04
                vehicle_side.frame()
                client.wait_rx_bytes(vehicle_side.sent)
                assert loop.step()

        grown = _growth(run, warmup=RING + 300, n=1500)
    finally:
        client.close()
    assert client.timesync_synced and client.attitude_at_vehicle_s(clock() + 99.99) is not None
    assert loop.log.steps == loop.log.frames == RING + 300 + 1500   # counted over the whole flight
    assert len(loop.log.rows) == RING
    assert grown < BOUND_BYTES, f"{grown} B kept over 1500 frames ({grown / 1500:.0f} B a frame)"
    assert FlightLog().keep == FLIGHT_LOG_ROWS and FlightLog(None).keep is None


@pytest.mark.slow
def test_firmware_with_endpoint_ticks_stop_growing():
    vehicle, fw, world, sensors = (configs.load_vehicle(), configs.load_firmware(),
                                   configs.load_world(), configs.load_sensors())
    sitl = Sitl(vehicle, fw, world, sensors, seed=3)
    store = ParamStore.open(fw, None)
    sitl.firmware.update_params(store.params)
    ep = Endpoint(sitl.firmware, store)
    sitl.attach_endpoint(ep)
    latency = LatencyLog(ep, window=128)       # fills in 512 ticks (< the warm-up)
    gcs = make_codec(255, 190)
    pilot = PilotInput(mode_switch=-1.0)
    guided = gcs.encode(M.MAVLink_command_long_message(       # as the ground station, until it holds
        1, 1, M.MAV_CMD_DO_SET_MODE, 0, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 20, 0, 0, 0, 0, 0))
    pending = []
    applied = []

    def run(n):
        for _ in range(n):
            k = sitl.firmware.tick_count
            if k % 100 == 0:
                pending.append(gcs.encode(M.MAVLink_heartbeat_message(
                    M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)))
                if sitl.firmware.mode != 20:
                    pending.append(guided)
            if k % 50 == 0:
                pending.append(gcs.encode(M.MAVLink_timesync_message(0, k * 10**7)))
            if k % 1000 == 0:
                pending.append(gcs.encode(M.MAVLink_request_data_stream_message(1, 1, 0, 50, 1)))
            if k % 4 == 0:
                latency.captured(sitl.world.t_s)
                pending.append(gcs.encode(M.MAVLink_set_attitude_target_message(
                    int(round(sitl.world.t_s * 1e3)), 1, 1, 0b111, [1.0, 0.0, 0.0, 0.0],
                    0, 0, 0, 0.0)))
            data = b"".join(pending)
            pending.clear()
            out = sitl.step(pilot, data)
            gcs.parse_buffer(out)                  # the ground side reads and keeps nothing
            latency.after_tick()
        applied.append(latency.count)

    grown = _growth(run, warmup=900, n=2100)
    assert applied[-1] - applied[0] >= 100      # setpoints went through the endpoint's log
    assert grown < BOUND_BYTES, f"{grown} B kept over 2100 ticks ({grown / 2100:.0f} B a tick)"


def test_truth_recorder_streams_complete_rows_and_keeps_none_in_memory():
    import socket

    from groundstation.sitl import TRUTH_PENDING_KEPT, TruthRecorder
    rec = TruthRecorder()
    codec = make_codec(1, 25)
    rng = np.random.default_rng(5)
    sent = {}
    order = list(range(600)) + [7]          # time 7 again: the last copy is the one kept
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for n, k in enumerate(order):
            v = np.float32(rng.normal(size=(5, 3))).astype(float)
            t_us = 10_000 * (k + 1)
            sent[t_us] = v
            att = codec.encode(M.MAVLink_sim_state_message(1, 0, 0, 0, *v[4], *[0.0] * 14))
            vecs = b"".join(codec.encode(M.MAVLink_debug_vect_message(name.encode(), t_us, *v[i]))
                            for i, name in enumerate(("TRUTH_POS", "TRUTH_VEL", "TRUTH_DECK", "TRUTH_DCEN")))
            tx.sendto(att + vecs, ("127.0.0.1", rec.port))
            if n % 100 == 99:
                assert rec.wait_rows(n + 1, timeout_s=30.0)
        # a datagram cut short: a row that never completes, and never piles up
        for k in range(3 * TRUTH_PENDING_KEPT):
            tx.sendto(codec.encode(M.MAVLink_debug_vect_message(b"TRUTH_POS", 10**9 + k, 0, 0, 0)),
                      ("127.0.0.1", rec.port))
        assert rec.wait_rows(len(order) + 3 * TRUTH_PENDING_KEPT, timeout_s=30.0)
    finally:
        tx.close()
        rec.close()
    assert len(rec.rows) <= TRUTH_PENDING_KEPT and rec.complete_rows == len(order)
    table = rec.table()
    keys = sorted(sent)
    assert np.array_equal(table["t"], np.array(keys, dtype=float) * 1e-6)
    for i, name in enumerate(("pos", "vel", "deck", "centre", "att")):
        assert np.array_equal(table[name], np.array([sent[k][i] for k in keys]))
    assert rec.latest()["t"] == 10_000 * 8 * 1e-6 and rec.latest()["TRUTH_POS"] == tuple(sent[80_000][0])


def test_mission_log_keeps_its_newest_lines():
    from groundstation import mission as ms
    state = ms.MissionState()
    for k in range(3 * ms.MISSION_LOG_KEPT):
        state = ms._go(state, ms.Phase.HOLD if k % 2 else ms.Phase.HOVER, float(k), f"line {k}")
    assert len(state.log) == ms.MISSION_LOG_KEPT
    assert state.log[-1].endswith(f"line {3 * ms.MISSION_LOG_KEPT - 1}")
    assert state.log[0].endswith(f"line {2 * ms.MISSION_LOG_KEPT}")
