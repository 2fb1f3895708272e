"""The camera's memory: building one and taking a frame must stay well under the emulator's
300 MB peak-RSS budget (the issue), which it shares with the simulator and numba.

What the default scene needs (640x480, 2048 px floor tile repeated 2x2, 1.2 m deck):

* kept: the texture atlas (4098 x 7352 uint8, 30 MB: the floor's 4096 px pyramid with its
  wrapped borders, the deck's), the cached 4 MB floor tile, ~2 MB of ray tables;
* transient, while the floor is generated (before the atlas exists): two float32 2048 px
  images and a complex64 half-spectrum, ~50 MB;
* the allocator keeps some freed memory (~15 MB), and loading the cached numba kernels
  costs ~2 MB (compiling them, when the cache is stale, ~20 MB more).

Measured: construction plus a first capture raise the peak by ~65 MB (~80 MB with a cold
numba cache); it used to be ~170-190 MB (float64 temporaries, a tiled and a padded copy of every
floor level besides the atlas).  The bound, 100 MB, leaves room for allocator noise and
still fails on any return of a whole extra copy of the floor (~20-30 MB) plus the old
temporaries.
"""
import json
import subprocess
import sys
import textwrap

BOUND_MB = 100

SCRIPT = textwrap.dedent("""
    import json, resource
    import numpy as np
    import cv2
    from flightmath.camera import CameraParams
    from flightmath.quaternion import from_euler, to_matrix
    from firmware_sim.world.camera import Camera, SceneParams
    from firmware_sim.world.platform import Platform, PlatformParams

    def peak_mb():
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0

    # numba's machinery up first, as in the emulator (the simulator's kernels load it).
    to_matrix(np.array([1.0, 0.0, 0.0, 0.0]))
    plat = Platform(PlatformParams())
    q = from_euler(0.05, -0.1, 0.3)
    before = peak_mb()
    cam = Camera(CameraParams(), SceneParams(), np.random.default_rng(0))
    frame = cam.expose(np.array([0.5, 0.3, -1.5]), q, np.zeros(3), np.zeros(3), 0.04, plat)
    after = peak_mb()
    print(json.dumps({"before_mb": before, "after_mb": after,
                      "std": float(frame.image.std())}))
""")


def test_camera_construction_and_capture_peak_rss():
    out = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["std"] > 10                        # a textured frame was rendered
    grown = r["after_mb"] - r["before_mb"]
    assert grown < BOUND_MB, f"Camera + one capture raised peak RSS by {grown:.0f} MB: {r}"
