"""Thesis simulation 2 (figures 5.5-5.7) reproduced as PNG files."""
import subprocess
import sys

import numpy as np
import pytest

from groundstation.figures import thesis_sim2


@pytest.mark.parametrize("index", [0, 1, 2])
def test_landing_on_ideal_flow_descends_monotonically_and_touches_softly(index):
    motion = thesis_sim2.motions(seed=0)[index]
    run = thesis_sim2.simulate(motion, k=15.0, w_star=0.2, h0=1.5)
    h, t = run["h"], run["t"]
    assert run["touchdown"] is not None
    assert np.all(np.diff(h[t > 1.0]) < 0)              # relative height only ever falls
    # Constant divergence: the relative height decays at w* (to first order).
    late = (t > 3.0) & (h > 0.1)
    rate = -np.polyfit(t[late], np.log(h[late]), 1)[0]
    assert rate == pytest.approx(0.2, rel=0.05)
    assert run["touchdown"]["rel_speed_m_s"] < 0.05


@pytest.mark.slow
def test_figure_command_writes_three_pngs(tmp_path):
    import matplotlib.image as mpimg
    out = subprocess.run([sys.executable, "-m", "groundstation.cli", "figure", "thesis-sim2",
                          "--out", str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    pngs = sorted(tmp_path.glob("thesis_sim2_*.png"))
    assert [p.stem for p in pngs] == ["thesis_sim2_sine", "thesis_sim2_still", "thesis_sim2_sum_of_sines"]
    for p in pngs:
        img = mpimg.imread(p)
        assert img.shape[0] > 500 and img.shape[1] > 500
        assert img.std() > 0.05                           # not a blank canvas
