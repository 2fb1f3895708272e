"""Lockstep firmware + world step rate, without a camera, against real time.

Prints one JSON line: simulated seconds per wall second (the real-time
factor; the issue asks for >= 100 on one core), and the cost of one 10 ms
tick split into world and firmware.  Real time is the reference: a factor of
1.0 means the emulator only just keeps up with the vehicle.
"""
import json
import time

from firmware_sim import configs
from firmware_sim.sitl import PilotInput, Sitl, demo_script


def _measure(sitl, pilot, n):
    t_world = t_fw = 0.0
    pwm = sitl.pwm
    start = time.perf_counter()
    for _ in range(n):
        a = time.perf_counter()
        frame = sitl.world.step(pwm, pilot.sticks())
        b = time.perf_counter()
        pwm = sitl.firmware.tick(frame)
        t_fw += time.perf_counter() - b
        t_world += b - a
    sitl.pwm = pwm
    return time.perf_counter() - start, t_world, t_fw


def main(seconds: float = 10.0, repeats: int = 5) -> None:
    vehicle, fw, world, sensors = (configs.load_vehicle(), configs.load_firmware(),
                                   configs.load_world(), configs.load_sensors())
    Sitl(vehicle, fw, world, sensors, seed=1).run(demo_script(hover_s=1.0))  # compile + warm up
    sitl = Sitl(vehicle, fw, world, sensors, seed=2)
    sitl.run(demo_script(hover_s=1.0)[:5])   # arm and climb: measure in hover, armed, busy
    pilot = PilotInput(throttle=0.5, mode_switch=0.0)
    n = int(seconds / sitl.tick_s)
    # The machine is shared: report the best of several runs (least disturbed)
    # and the median, each against real time.
    runs = sorted((_measure(sitl, pilot, n) for _ in range(repeats)), key=lambda r: r[0])
    best, median = runs[0], runs[len(runs) // 2]
    print(json.dumps({
        "benchmark": "sitl_lockstep_step",
        "sim_seconds_per_run": seconds,
        "runs": repeats,
        "realtime_factor_best": round(seconds / best[0], 1),
        "realtime_factor_median": round(seconds / median[0], 1),
        "tick_us_best": round(best[0] / n * 1e6, 1),
        "world_us_per_tick_best": round(best[1] / n * 1e6, 1),
        "firmware_us_per_tick_best": round(best[2] / n * 1e6, 1),
        "armed_at_end": sitl.firmware.armed,
    }))


if __name__ == "__main__":
    main()
