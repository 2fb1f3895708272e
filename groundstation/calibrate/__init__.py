"""Calibration tools of the ground station (camera, magnetometer, RC, vehicle identification).

* :mod:`.mag` (pure fit of model (3.1), coverage, degeneracy), :mod:`.mag_collect`
  (readings from the vehicle), :mod:`.mag_csv` (``mx,my,mz`` files), :mod:`.plots`
  (figures 3.6/3.7) -- thesis 3.2.2;
* :mod:`.rc` -- transmitter end points, thesis 3.2.1;
* :mod:`.camera`, :mod:`.chessboard` -- thesis 3.2.3;
* :mod:`.identify` -- b and kappa, thesis 4.4;
* :mod:`.toml_out` -- a complete firmware TOML with one table set (tomlkit: the
  user's layout and comments kept), written atomically;
* :mod:`.commands` -- the ``groundstation calibrate`` / ``identify`` command lines.
"""
