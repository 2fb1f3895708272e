"""Tick time of the 100 Hz loop under message floods, in-process through the real codec.

A SITL with its MAVLink endpoint is stepped tick by tick; before each tick
the UART "receives" one tick's share of a flood at ``--rate`` packets per
second (10,000/s: the adversarial run's TCP flood) of one kind:

* PARAM_SET (ATT_ALPHA, alternating values, so every one is a change),
  also with an EEPROM file (``--eeprom`` in the emulator);
* COMMAND_LONG (REQUEST_MESSAGE, SET_MESSAGE_INTERVAL, DO_SET_MODE in turn);
* PARAM_REQUEST_LIST;
* garbage (random bytes, the same number of bytes as the PARAM_SET flood).

Each tick's wall time (``Sitl.step``: receive + firmware + world + transmit)
is measured; per flood the worst and median tick, and the same for a
no-flood reference in the same run, as ratios.  ``param_set_us`` is the cost
of one PARAM_SET: (median tick with one PARAM_SET a tick) - (reference median).
The last line printed is one JSON object.

    python benchmarks/bench_flood.py [--ticks 300] [--rate 10000]
"""
import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from firmware_sim import configs
from firmware_sim.firmware.endpoint import Endpoint
from firmware_sim.firmware.param_table import ParamStore
from firmware_sim.sitl import PilotInput, Sitl, demo_script
from flightmath.mavlink_codec import make_codec, mavlink as M


def _rig(eeprom=None, seed=3):
    vehicle, fw, world, sensors = (configs.load_vehicle(), configs.load_firmware(),
                                   configs.load_world(), configs.load_sensors())
    sitl = Sitl(vehicle, fw, world, sensors, seed=seed)
    store = ParamStore.open(fw, eeprom)
    ep = Endpoint(sitl.firmware, store)
    sitl.attach_endpoint(ep)
    pilot = PilotInput(mode_switch=-1.0)
    for _ in range(150):               # past the gyro calibration
        sitl.step(pilot)
    return sitl, pilot


def _flood(kind, n, gcs, rng):
    """``n`` packets (or the bytes of n PARAM_SETs) of one kind."""
    if kind == "garbage":
        size = len(bytes(M.MAVLink_param_set_message(1, 1, b"ATT_ALPHA", 1.0, 9).pack(gcs)))
        return rng.integers(0, 256, n * size, dtype=np.uint8).tobytes()
    out = bytearray()
    for i in range(n):
        if kind.startswith("PARAM_SET"):
            msg = M.MAVLink_param_set_message(1, 1, b"ATT_ALPHA", 3.0 + 0.5 * (i % 2),
                                              M.MAV_PARAM_TYPE_REAL32)
        elif kind == "COMMAND_LONG":
            msg = (M.MAVLink_command_long_message(1, 1, M.MAV_CMD_REQUEST_MESSAGE, 0,
                                                  M.MAVLINK_MSG_ID_SYSTEM_TIME, 0, 0, 0, 0, 0, 0),
                   M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                  M.MAVLINK_MSG_ID_SYSTEM_TIME, 1e6, 0, 0, 0, 0, 0),
                   M.MAVLink_command_long_message(1, 1, M.MAV_CMD_DO_SET_MODE, 0,
                                                  M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, 0, 0, 0, 0, 0),
                   )[i % 3]
        elif kind == "PARAM_REQUEST_LIST":
            msg = M.MAVLink_param_request_list_message(1, 1)
        else:
            raise ValueError(kind)
        out += gcs.encode(msg)
    return bytes(out)


def _run(kind, per_tick, ticks, seed):
    with tempfile.TemporaryDirectory() as tmp:
        eeprom = Path(tmp) / "eeprom.txt" if kind.endswith("+eeprom") else None
        sitl, pilot = _rig(eeprom, seed)
        gcs = make_codec(255, 190)
        rng = np.random.default_rng(seed)
        times = []
        for _ in range(ticks):
            data = _flood(kind, per_tick, gcs, rng) if kind != "none" and per_tick else b""
            a = time.perf_counter()
            sitl.step(pilot, data)
            times.append(time.perf_counter() - a)
        if eeprom is not None:
            sitl.endpoint.store.flush() if hasattr(sitl.endpoint.store, "flush") else None
        return times, sitl.firmware.tick_count


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=300, help="ticks per flood (simulated 10 ms each)")
    ap.add_argument("--rate", type=float, default=10_000.0, help="flood packets per second")
    args = ap.parse_args()
    if args.ticks < 10 or args.rate <= 0:
        ap.error("--ticks must be >= 10 and --rate > 0")
    Sitl(configs.load_vehicle(), configs.load_firmware(), configs.load_world(),
         configs.load_sensors(), seed=1).run(demo_script(hover_s=0.5))   # compile + warm up
    per_tick = max(1, round(args.rate / 100))
    ref, _ = _run("none", 0, args.ticks, 1)
    ref_median = statistics.median(ref)
    one, _ = _run("PARAM_SET", 1, args.ticks, 2)
    out = {"benchmark": "flood", "ticks_per_flood": args.ticks, "packets_per_s": args.rate,
           "reference": {"median_us": round(ref_median * 1e6, 1), "worst_us": round(max(ref) * 1e6, 1)},
           "param_set_us": round((statistics.median(one) - ref_median) * 1e6, 1)}
    for kind in ("PARAM_SET", "PARAM_SET+eeprom", "COMMAND_LONG", "PARAM_REQUEST_LIST", "garbage"):
        times, ticks = _run(kind, per_tick, args.ticks, 4)
        med, worst = statistics.median(times), max(times)
        out[kind] = {"median_us": round(med * 1e6, 1), "worst_us": round(worst * 1e6, 1),
                     "median_ratio": round(med / ref_median, 2), "worst_ratio": round(worst / ref_median, 2),
                     "ticks_run": ticks}
        print(f"{kind}: median {med * 1e6:.0f} us, worst {worst * 1e6:.0f} us", flush=True)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
