"""Screenshots of the Rerun viewer on a saved recording, headless (docs/img).

    python -m groundstation.telemetry.screenshot FLIGHT.rrd OUT.png [--tab flight]
                                                 [--size 1800x1000] [--speed 1000]

Runs the ``rerun`` viewer of the installed rerun-sdk under Xvfb (``xvfb-run``) on Mesa's
software Vulkan driver (Debian: ``apt-get install mesa-vulkan-drivers xvfb``) with the
tuning blueprint on the chosen tab, played back ``--speed`` times faster than real time
with no looping, so the viewer shows the end of the recording when it takes the picture
(``rerun --screenshot-to``).  The Xvfb screen is larger than the window so the pointer,
which Xvfb puts in the middle of the screen, hovers over nothing.  A recording cut at the
moment wanted (e.g. ``groundstation sitl --max-time``) is the way to pick the moment.
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path


def screenshot(rrd, out_png, *, tab: str | int = "flight", size: str = "1800x1000",
               speed: float = 1000.0, timeout_s: float = 600.0,
               app_id: str = "flowland") -> Path:
    import rerun.blueprint as rrb

    from .rerun_log import tuning_blueprint
    if shutil.which("xvfb-run") is None:
        raise RuntimeError("xvfb-run not found (apt-get install xvfb mesa-vulkan-drivers)")
    rerun_exe = Path(sys.executable).with_name("rerun")
    if not rerun_exe.exists():
        rerun_exe = Path(shutil.which("rerun") or "rerun")
    tabs = ["flight", "control", "flow quality", "vehicle & link"]
    active = tabs.index(tab) if isinstance(tab, str) else int(tab)
    out_png = Path(out_png).resolve()
    with tempfile.TemporaryDirectory() as tmp:
        bp = Path(tmp) / "shot.rbl"
        tuning_blueprint(active_tab=active, time_panel=rrb.TimePanel(
            state="collapsed", playback_speed=speed, loop_mode="off")).save(app_id, bp)
        w, h = (int(v) for v in size.lower().split("x"))
        env = dict(os.environ, WGPU_BACKEND="vulkan")
        icd = Path("/usr/share/vulkan/icd.d/lvp_icd.x86_64.json")
        if icd.exists():
            env["VK_ICD_FILENAMES"] = str(icd)
        env.setdefault("XDG_RUNTIME_DIR", tmp)
        cmd = ["xvfb-run", "-a", "-s", f"-screen 0 {3 * w}x{3 * h}x24", str(rerun_exe),
               str(Path(rrd).resolve()), str(bp), "--window-size", size,
               "--screenshot-to", str(out_png)]
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout_s,
                              cwd=tmp)
        if proc.returncode != 0 or not out_png.exists():
            raise RuntimeError(f"rerun --screenshot-to failed ({proc.returncode}):\n"
                               + (proc.stderr or proc.stdout)[-2000:])
    return out_png


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("rrd")
    p.add_argument("out")
    p.add_argument("--tab", default="flight")
    p.add_argument("--size", default="1800x1000")
    p.add_argument("--speed", type=float, default=1000.0)
    p.add_argument("--app-id", default="flowland", help="flowland-replay for a replay's view")
    a = p.parse_args(argv)
    print(screenshot(a.rrd, a.out, tab=a.tab, size=a.size, speed=a.speed, app_id=a.app_id))
    return 0


if __name__ == "__main__":
    sys.exit(main())
