"""Compiled kernels are cached in a user folder, so an installed package whose own folder is
not writable still caches (issue 10); an unusable cache folder is not an error."""
import os
import subprocess
import sys

PROBE = ("import numpy as np; from flightmath import quaternion as q; "
         "from flightmath._jit import cache_dir; q.mul(np.ones(4), np.ones(4)); print(cache_dir())")


def _probe(env_extra):
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(env_extra)
    r = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    return r.stdout.strip()


def test_kernels_are_cached_under_the_user_cache_folder(tmp_path):
    where = _probe({"XDG_CACHE_HOME": str(tmp_path)})
    assert where == str(tmp_path / "flowland" / "numba")
    cached = [p for p in (tmp_path / "flowland" / "numba").rglob("*") if p.suffix in (".nbi", ".nbc")]
    assert any(p.name.startswith("quaternion.mul") for p in cached), cached


def test_an_unusable_cache_folder_falls_back_to_numba_s_own(tmp_path):
    blocker = tmp_path / "not-a-folder"
    blocker.write_text("")                      # mkdir under a file fails, even as root
    assert _probe({"XDG_CACHE_HOME": str(blocker)}) == "None"


def test_the_user_s_numba_cache_dir_wins(tmp_path):
    assert _probe({"NUMBA_CACHE_DIR": str(tmp_path / "mine")}) == str(tmp_path / "mine")
