"""Pure math shared by the ground station and the firmware emulator.

Conventions (DESIGN.md section 2), fixed here and nowhere else:

* inertial frame NED, body frame FRD, gravity ``+g e3`` in NED;
* quaternions ``(w, x, y, z)``, scalar first, Hamilton product, rotating body
  vectors into NED: ``v_ned = R(q) v_body`` (MAVLink ATTITUDE_QUATERNION);
* SI units everywhere.

Nothing in this package does I/O except :mod:`flightmath.params`, which reads
TOML files and turns them into frozen dataclasses.
"""
