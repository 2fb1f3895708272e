"""Robust conditioned observer: the thesis's conditioning, VQF's accelerometer handling.

Why a variant (issue 15): on real recordings the conditioned observer (4.2)-(4.7)
takes linear acceleration for gravity.  Its tilt correction ``k1 u_B x u^_B``
acts on the instantaneous specific force, so any horizontal acceleration
lasting longer than ``1/k1`` (1 s) tilts the estimate by ``atan(|a_h|/g)``.
Skipping samples where ``|a| != g`` does not help: ``|a| = g`` still admits a
horizontal acceleration.

The idea taken from VQF (Laidig & Seel 2023, sections 3.2-3.4; this is a
re-derivation, not a port): low-pass the specific force **in a quasi-inertial
frame**.  Let ``I`` be the frame obtained by strapdown integration of the
bias-corrected gyro alone, ``q_I`` its body -> I quaternion, and the estimate
``q = delta (x) q_I`` (body -> NED), with ``delta`` the accumulated
corrections.  In ``I`` (which differs from NED only by the slowly growing gyro
drift), the specific force is ``R_I f_B = dv/dt - g e3``, so its mean over a
window ``T`` is ``-g e3 + (v(t) - v(t-T))/T``: linear acceleration averages
out because velocity stays bounded, while gravity is kept.  A body-frame
filter cannot do this: the body rotates under the acceleration.

The same identity is why rotor drag needs no separate model in flight: the
accelerometer of a multirotor reads thrust plus rotor drag, never gravity,
and its body-horizontal part is drag, ``-mu v_B``, not tilt.  Rotated into
``I`` and integrated, thrust plus drag is exactly ``dv/dt - g``: in steady
flight (constant velocity) the drag is balanced by the tilted thrust and the
filtered vector is vertical; while the vehicle accelerates, the error is
``dv/T``, bounded by the velocity change over the window instead of
``atan(|drag|/g)`` held for as long as the drag lasts.  A drag-model
correction would need the velocity, which the attitude observer does not
have; the inertial low pass needs nothing.

Per update (``dt`` may vary), with ``a_B`` the specific force, ``m_B`` the
field, ``v_I = pi(e3) m_I/|pi(e3) m_I|`` the reference heading (4.3):

    q_I  <- q_I (x) exp((Omega_y - b) dt)                               (4.5)-(4.6)
    f    =  LP(R(q_I) a_B)              2nd-order Butterworth, f_c = sqrt(2)/(2 pi tau_acc)
    u    =  -R(delta) f / |f|          (filtered "down" in the estimated NED frame)
    delta <- exp(angle(u, e3) unit(u x e3)) (x) delta                  inclination, full step
    q    =  delta (x) q_I
    h    =  pi(e3) R(q) m_B,  psi = angle from h to v_I about e3
    delta <- exp(k_m psi e3) (x) delta  if the field is undisturbed     heading only
    b    <- b - R(q)^T theta / tau_b  (motion),  b -> lp(Omega_y) at rest

Conditioning (thesis property 4) holds by construction: the only correction
that uses the magnetometer is a rotation about the NED vertical ``e3``
applied on the left, ``R' = R_z R``, and ``R'^T e3 = R^T e3``: the body's
estimated vertical, i.e. roll and pitch, cannot move.  The inclination
correction's axis ``u x e3`` is horizontal, so the accelerometer, in turn,
never changes the heading.

Why a full inclination step on the filtered vector: the filter state ``f``
lives in ``I`` and is never rotated by the corrections, so the correction
follows the *filtered* data (time constant ``tau_acc``), not the raw samples;
a partial step on top would just add a second, unneeded lag.  The low pass is
VQF's: a second-order Butterworth (40 dB/decade, so a person running round
the mocap room, whose centripetal acceleration turns once a lap, leaks far
less than through a first-order filter of the same delay).

Gyro bias.  (i) Rest detection (VQF 3.5): the deviations of gyro and
accelerometer from their own low passes below thresholds for ``rest_min_s``;
at rest the bias follows the low-passed gyro with ``tau_rest`` (about 1 s,
against the thesis's ``k1/k3 = 32 s``).  (ii) In motion, the correction
``theta`` (rotation vector of this step's corrections, NED) is what a bias
error ``b~`` makes necessary: the drift of ``q_I`` is ``R b~ dt``, so
``b <- b - R^T theta / tau_b`` is the thesis's integral action (4.7) on the
corrections, with ``tau_b >> tau_acc`` for a stable loop.  ``|b| <= bias_clip``.

Magnetic disturbance (after VQF 3.6): the field is trusted only while
``| |m_B|/n_ref - 1 | <= mag_norm_tol`` and the dip of ``R(q) m_B`` is within
``mag_dip_tol`` of ``dip_ref``, and only after ``mag_settle_s`` of undisturbed
readings; otherwise the heading is held on the gyro.  ``n_ref, dip_ref`` start
from ``m_I`` and follow the undisturbed field slowly (``mag_ref_tau``): indoors,
and with a reference guessed from the first second, the local field is not
the one the reference names.  A field that stays "disturbed" but steady (norm
and dip within the same tolerances of a running candidate) for
``mag_new_s`` (a quarter of it before any field was accepted) while the body
turns (``|Omega| > mag_new_min_gyro``, else nothing tells a steady offset from
a steady field) becomes the new reference: a long-lasting change is the
environment, not a disturbance.

What it does not fix (measured in SITL, issue 15): hands-off ALT_HOLD still drifts
metres in 10 s with every observer here (robust ~3 m, conditioned ~4, VQF ~2.5,
3 seeds).  A steady acceleration is indistinguishable from tilt for any filter
that takes the mean acceleration as zero, and in closed loop the vehicle's
drift *is* a steady acceleration produced by the tilt error itself; breaking
that needs velocity (optical flow, or a drag-model velocity observer), not a
better low pass.

State: ``q`` and ``b`` in :class:`ObserverState`, the rest in ``aux`` (see
``AUX_*`` below).  If the caller hands a ``q`` other than the last one
returned (a reset, the replay's TRIAD start), the filter restarts from it:
``q_I = q``, ``delta = 1``, the low pass primed with the current sample.
"""
from __future__ import annotations

import math

import numpy as np

from flightmath._jit import njit

_CAND_TAU_S = 1.0        # the candidate field's norm/dip low pass
_FIRST_NEW_FRACTION = 0.25  # before any field was accepted, a steady one is taken this much sooner

# aux layout
AUX_QI = 0        # 4: body -> I (gyro strapdown)
AUX_DELTA = 4     # 4: I -> NED corrections
AUX_S = 8         # 3: Butterworth state w1 (low pass of R(q_I) a_B, in I)
AUX_F = 11        # 3: Butterworth state w2
AUX_GLP = 14      # 3: low-passed gyro (rest detector)
AUX_ALP = 17      # 3: low-passed accelerometer (rest detector)
AUX_REST_T = 20   # time at rest so far, s
AUX_MAG_T = 21    # time the field has looked undisturbed, s
AUX_QOUT = 22     # 4: the q last returned (detects an external reset)
AUX_REST = 26     # 1.0 while at rest (diagnostic)
AUX_MAGDIST = 27  # 1.0 while the field is judged disturbed (diagnostic)
AUX_REF_N = 28    # reference field norm (starts at |m_I|, then tracks the undisturbed field)
AUX_REF_DIP = 29  # reference dip, rad
AUX_CAND_N = 30   # a steady "disturbed" field: candidate norm
AUX_CAND_DIP = 31
AUX_CAND_T = 32   # how long the candidate has been steady, s
AUX_MAG_SEEN = 33  # 1.0 once an undisturbed field has been used
AUX_INIT_N = 34   # samples averaged so far in the start-up phase (0 once it is over)
AUX_INIT_T = 35   # its duration so far, s
AUX_MAG_N = 36    # heading corrections since the restart (start-up gain 1/n)
AUX_LEN = 37


def initial_aux() -> np.ndarray:
    """An aux vector that makes the next step (re)start from the state's ``q``."""
    aux = np.zeros(AUX_LEN)
    aux[AUX_QOUT] = np.nan
    return aux


# Small-vector helpers on tuples of floats: compiled and inlined by LLVM, they keep the
# numbers in registers, so the update allocates only its three outputs (the firmware
# pays every allocation at 100 Hz).

@njit(cache=True)
def _qmul(a0, a1, a2, a3, b0, b1, b2, b3):
    return (a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3,
            a0 * b1 + a1 * b0 + a2 * b3 - a3 * b2,
            a0 * b2 - a1 * b3 + a2 * b0 + a3 * b1,
            a0 * b3 + a1 * b2 - a2 * b1 + a3 * b0)


@njit(cache=True)
def _qnorm(q0, q1, q2, q3):
    n = 1.0 / math.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)
    return q0 * n, q1 * n, q2 * n, q3 * n


@njit(cache=True)
def _rot(q0, q1, q2, q3, x, y, z):
    """``R(q) v`` (body -> frame)."""
    return ((1 - 2 * (q2 * q2 + q3 * q3)) * x + 2 * (q1 * q2 - q0 * q3) * y + 2 * (q1 * q3 + q0 * q2) * z,
            2 * (q1 * q2 + q0 * q3) * x + (1 - 2 * (q1 * q1 + q3 * q3)) * y + 2 * (q2 * q3 - q0 * q1) * z,
            2 * (q1 * q3 - q0 * q2) * x + 2 * (q2 * q3 + q0 * q1) * y + (1 - 2 * (q1 * q1 + q2 * q2)) * z)


@njit(cache=True)
def _exp(x, y, z):
    """``exp(r)`` as a quaternion, exact for any angle (Taylor near zero)."""
    ang = math.sqrt(x * x + y * y + z * z)
    k = 0.5 - ang * ang / 48.0 if ang < 1e-6 else math.sin(0.5 * ang) / ang
    return math.cos(0.5 * ang), k * x, k * y, k * z


@njit(cache=True)
def _tilt_to_down(ux, uy, uz):
    """Rotation vector of the smallest rotation taking unit ``u`` onto ``e3``: axis
    ``u x e3 = (uy, -ux, 0)`` (horizontal), angle ``atan2(|u x e3|, u . e3)``."""
    sx, sy = uy, -ux
    sn = math.sqrt(sx * sx + sy * sy)
    if sn < 1e-12:
        if uz > 0.0:
            return 0.0, 0.0, 0.0
        return math.pi, 0.0, 0.0  # upside down: any horizontal axis
    k = math.atan2(sn, uz) / sn
    return k * sx, k * sy, 0.0


@njit(cache=True)
def _n3(x, y, z):
    return math.sqrt(x * x + y * y + z * z)


# p (gains), one float array so the compiled call unboxes one argument, not twenty:
P_TAU_ACC, P_TAU_MAG, P_TAU_BIAS, P_BIAS_CLIP, P_REST_GYRO_TH, P_REST_ACC_TH, P_REST_MIN_S, \
    P_TAU_REST, P_TAU_REST_LP, P_MAG_NORM_TOL, P_MAG_DIP_TOL, P_MAG_SETTLE_S, P_MAG_REF_TAU, \
    P_MAG_NEW_S, P_MAG_NEW_MIN_GYRO, P_BIAS_MAX_RATE = range(16)
P_M_REF = 16   # 3: m_I
P_V_REF = 19   # 3: v_I
P_LEN = 22


@njit(cache=True)
def robust_step(q, bias, aux, gyro, accel, mag, dt, p):
    """One update; returns ``(q, bias, aux)`` (new arrays, inputs untouched).  ``p``: P_*."""
    tau_acc, tau_mag, tau_bias, bias_clip = p[P_TAU_ACC], p[P_TAU_MAG], p[P_TAU_BIAS], p[P_BIAS_CLIP]
    mag_norm_tol, mag_dip_tol = p[P_MAG_NORM_TOL], p[P_MAG_DIP_TOL]
    gx, gy, gz = gyro[0], gyro[1], gyro[2]
    ax, ay, az = accel[0], accel[1], accel[2]
    mx, my, mz = mag[0], mag[1], mag[2]
    bx, by, bz = bias[0], bias[1], bias[2]
    o = aux.copy()
    sq2 = math.sqrt(2.0)

    restart = False
    for i in range(4):
        if not (o[AUX_QOUT + i] == q[i]):  # NaN (fresh aux) or a q set from outside
            restart = True
    if restart:
        for i in range(4):
            o[AUX_QI + i] = q[i]
            o[AUX_DELTA + i] = 0.0
        o[AUX_DELTA] = 1.0
        a0x, a0y, a0z = _rot(q[0], q[1], q[2], q[3], ax, ay, az)
        o[AUX_S], o[AUX_S + 1], o[AUX_S + 2] = a0x, a0y, a0z  # start-up: S holds the running mean
        o[AUX_GLP], o[AUX_GLP + 1], o[AUX_GLP + 2] = gx, gy, gz
        o[AUX_ALP], o[AUX_ALP + 1], o[AUX_ALP + 2] = ax, ay, az
        o[AUX_REST_T] = 0.0
        o[AUX_MAG_T] = p[P_MAG_SETTLE_S]  # trust the reference from the start
        mr0, mr1, mr2 = p[P_M_REF], p[P_M_REF + 1], p[P_M_REF + 2]
        rn = _n3(mr0, mr1, mr2)
        o[AUX_REF_N] = rn
        o[AUX_REF_DIP] = math.asin(min(1.0, max(-1.0, mr2 / rn)))
        o[AUX_CAND_T] = 0.0
        o[AUX_MAG_SEEN] = 0.0
        o[AUX_INIT_N] = 1.0
        o[AUX_INIT_T] = 0.0
        o[AUX_MAG_N] = 0.0

    # --- rest detection (before the bias is used, so a rest sample corrects at once)
    k_lp = 1.0 - math.exp(-dt / p[P_TAU_REST_LP])
    glx = o[AUX_GLP] + k_lp * (gx - o[AUX_GLP])
    gly = o[AUX_GLP + 1] + k_lp * (gy - o[AUX_GLP + 1])
    glz = o[AUX_GLP + 2] + k_lp * (gz - o[AUX_GLP + 2])
    alx = o[AUX_ALP] + k_lp * (ax - o[AUX_ALP])
    aly = o[AUX_ALP + 1] + k_lp * (ay - o[AUX_ALP + 1])
    alz = o[AUX_ALP + 2] + k_lp * (az - o[AUX_ALP + 2])
    o[AUX_GLP], o[AUX_GLP + 1], o[AUX_GLP + 2] = glx, gly, glz
    o[AUX_ALP], o[AUX_ALP + 1], o[AUX_ALP + 2] = alx, aly, alz
    rest_gyro_th = p[P_REST_GYRO_TH]
    still = (_n3(gx - glx, gy - gly, gz - glz) < rest_gyro_th
             and _n3(ax - alx, ay - aly, az - alz) < p[P_REST_ACC_TH]
             and _n3(glx, gly, glz) < bias_clip + rest_gyro_th)
    o[AUX_REST_T] = o[AUX_REST_T] + dt if still else 0.0
    at_rest = o[AUX_REST_T] >= p[P_REST_MIN_S]
    o[AUX_REST] = 1.0 if at_rest else 0.0
    if at_rest:
        k_r = 1.0 - math.exp(-dt / p[P_TAU_REST])
        bx += k_r * (glx - bx)
        by += k_r * (gly - by)
        bz += k_r * (glz - bz)

    # --- gyro strapdown in I (4.5)-(4.6)
    e0, e1, e2, e3 = _exp((gx - bx) * dt, (gy - by) * dt, (gz - bz) * dt)
    i0, i1, i2, i3 = _qnorm(*_qmul(o[AUX_QI], o[AUX_QI + 1], o[AUX_QI + 2], o[AUX_QI + 3], e0, e1, e2, e3))

    # --- specific force low-passed in I: 2nd-order Butterworth, f_c = sqrt(2)/(2 pi tau_acc)
    # (VQF's choice: the same mean delay tau_acc as a first-order filter, but -40 dB/decade).
    # Bilinear transform with prewarping, coefficients from this step's dt (irregular dt ok);
    # direct form II transposed, states w1 = aux[S], w2 = aux[F].
    kk = math.tan(sq2 / (2.0 * tau_acc) * dt)
    nrm = 1.0 / (1.0 + sq2 * kk + kk * kk)
    c_b0 = kk * kk * nrm
    c_a1 = 2.0 * (kk * kk - 1.0) * nrm
    c_a2 = (1.0 - sq2 * kk + kk * kk) * nrm
    aix, aiy, aiz = _rot(i0, i1, i2, i3, ax, ay, az)
    if o[AUX_INIT_N] > 0.0:
        # Start-up (as VQF does): for the first tau_acc the output is the running mean of
        # the samples since the restart -- a filter primed with one sample would carry that
        # sample's linear acceleration for seconds -- then the Butterworth starts from it.
        n_init = o[AUX_INIT_N] + 1.0
        fx = o[AUX_S] + (aix - o[AUX_S]) / n_init
        fy = o[AUX_S + 1] + (aiy - o[AUX_S + 1]) / n_init
        fz = o[AUX_S + 2] + (aiz - o[AUX_S + 2]) / n_init
        o[AUX_INIT_N] = n_init
        o[AUX_INIT_T] += dt
        if o[AUX_INIT_T] >= tau_acc:
            o[AUX_INIT_N] = 0.0
            # steady state for the input f: w1 = (1 - b0) f, w2 = (b2 - a2) f, b2 = b0
            o[AUX_S], o[AUX_S + 1], o[AUX_S + 2] = (1.0 - c_b0) * fx, (1.0 - c_b0) * fy, (1.0 - c_b0) * fz
            o[AUX_F], o[AUX_F + 1], o[AUX_F + 2] = (c_b0 - c_a2) * fx, (c_b0 - c_a2) * fy, (c_b0 - c_a2) * fz
        else:
            o[AUX_S], o[AUX_S + 1], o[AUX_S + 2] = fx, fy, fz
    else:
        fx = c_b0 * aix + o[AUX_S]
        fy = c_b0 * aiy + o[AUX_S + 1]
        fz = c_b0 * aiz + o[AUX_S + 2]
        o[AUX_S] = 2.0 * c_b0 * aix - c_a1 * fx + o[AUX_F]
        o[AUX_S + 1] = 2.0 * c_b0 * aiy - c_a1 * fy + o[AUX_F + 1]
        o[AUX_S + 2] = 2.0 * c_b0 * aiz - c_a1 * fz + o[AUX_F + 2]
        o[AUX_F] = c_b0 * aix - c_a2 * fx
        o[AUX_F + 1] = c_b0 * aiy - c_a2 * fy
        o[AUX_F + 2] = c_b0 * aiz - c_a2 * fz

    # --- inclination: rotate the filtered "down" onto e3 (axis horizontal: no heading change)
    d0, d1, d2, d3 = o[AUX_DELTA], o[AUX_DELTA + 1], o[AUX_DELTA + 2], o[AUX_DELTA + 3]
    thx, thy, thz = 0.0, 0.0, 0.0
    fnx, fny, fnz = _rot(d0, d1, d2, d3, fx, fy, fz)
    fn = _n3(fnx, fny, fnz)
    if fn > 1e-6:
        thx, thy, thz = _tilt_to_down(-fnx / fn, -fny / fn, -fnz / fn)
        d0, d1, d2, d3 = _qnorm(*_qmul(*_exp(thx, thy, thz), d0, d1, d2, d3))

    # --- heading from the field's horizontal part, about e3 only (conditioning)
    q0, q1, q2, q3 = _qnorm(*_qmul(d0, d1, d2, d3, i0, i1, i2, i3))
    m_norm = _n3(mx, my, mz)
    mag_dist = True
    if m_norm > 1e-9:
        mnx, mny, mnz = _rot(q0, q1, q2, q3, mx, my, mz)
        dip = math.asin(min(1.0, max(-1.0, mnz / m_norm)))
        ref_norm, dip_ref = o[AUX_REF_N], o[AUX_REF_DIP]
        mag_dist = (abs(m_norm / ref_norm - 1.0) > mag_norm_tol) or (abs(dip - dip_ref) > mag_dip_tol)
        if mag_dist:
            # a steady new field? (candidate tracked with the same tolerances)
            cn, cd = o[AUX_CAND_N], o[AUX_CAND_DIP]
            if o[AUX_CAND_T] > 0.0 and abs(m_norm / cn - 1.0) <= mag_norm_tol \
                    and abs(dip - cd) <= mag_dip_tol:
                if _n3(gx - bx, gy - by, gz - bz) > p[P_MAG_NEW_MIN_GYRO]:
                    o[AUX_CAND_T] += dt
                k_c = 1.0 - math.exp(-dt / _CAND_TAU_S)
                o[AUX_CAND_N] = cn + k_c * (m_norm - cn)
                o[AUX_CAND_DIP] = cd + k_c * (dip - cd)
            else:
                o[AUX_CAND_N], o[AUX_CAND_DIP], o[AUX_CAND_T] = m_norm, dip, 1e-9
            need = p[P_MAG_NEW_S] if o[AUX_MAG_SEEN] > 0.5 else _FIRST_NEW_FRACTION * p[P_MAG_NEW_S]
            if o[AUX_CAND_T] >= need:
                o[AUX_REF_N], o[AUX_REF_DIP] = o[AUX_CAND_N], o[AUX_CAND_DIP]
                o[AUX_CAND_T] = 0.0
                mag_dist = False
        else:
            o[AUX_CAND_T] = 0.0
            k_ref = 1.0 - math.exp(-dt / p[P_MAG_REF_TAU])
            o[AUX_REF_N] = ref_norm + k_ref * (m_norm - ref_norm)
            o[AUX_REF_DIP] = dip_ref + k_ref * (dip - dip_ref)
        if mag_dist or math.hypot(mnx, mny) < 1e-9:
            o[AUX_MAG_T] = 0.0
        else:
            o[AUX_MAG_T] += dt
            o[AUX_MAG_SEEN] = 1.0
            if o[AUX_MAG_T] >= p[P_MAG_SETTLE_S]:
                # psi: angle about +e3 (down) from the measured horizontal h to v_I.
                # Start-up: gain 1/n (the running mean of the first headings) until the
                # steady gain is larger, so a poor initial heading is gone in seconds.
                vx, vy = p[P_V_REF], p[P_V_REF + 1]
                psi = math.atan2(mnx * vy - mny * vx, mnx * vx + mny * vy)
                o[AUX_MAG_N] += 1.0
                k_m = max(1.0 - math.exp(-dt / tau_mag), 1.0 / o[AUX_MAG_N])
                d0, d1, d2, d3 = _qnorm(*_qmul(*_exp(0.0, 0.0, k_m * psi), d0, d1, d2, d3))
                thz += k_m * psi
                q0, q1, q2, q3 = _qnorm(*_qmul(d0, d1, d2, d3, i0, i1, i2, i3))
    o[AUX_MAGDIST] = 1.0 if mag_dist else 0.0

    # --- bias in motion: the corrections are what the bias error made necessary.
    # Not during start-up (its corrections remove the initial error, not a drift), and a
    # correction faster than the largest admitted bias is clipped: it is not bias evidence.
    if not at_rest and o[AUX_INIT_N] == 0.0 and _n3(gx - bx, gy - by, gz - bz) < p[P_BIAS_MAX_RATE]:
        tbx, tby, tbz = _rot(q0, -q1, -q2, -q3, thx, thy, thz)  # R(q)^T theta
        nth = _n3(tbx, tby, tbz)
        if nth > bias_clip * dt:
            sc = bias_clip * dt / nth
            tbx, tby, tbz = tbx * sc, tby * sc, tbz * sc
        bx -= tbx / tau_bias
        by -= tby / tau_bias
        bz -= tbz / tau_bias
    nb = _n3(bx, by, bz)
    if nb > bias_clip:
        sc = bias_clip / nb
        bx, by, bz = bx * sc, by * sc, bz * sc

    o[AUX_QI], o[AUX_QI + 1], o[AUX_QI + 2], o[AUX_QI + 3] = i0, i1, i2, i3
    o[AUX_DELTA], o[AUX_DELTA + 1], o[AUX_DELTA + 2], o[AUX_DELTA + 3] = d0, d1, d2, d3
    o[AUX_QOUT], o[AUX_QOUT + 1], o[AUX_QOUT + 2], o[AUX_QOUT + 3] = q0, q1, q2, q3
    q_out = np.empty(4)
    q_out[0], q_out[1], q_out[2], q_out[3] = q0, q1, q2, q3
    b_out = np.empty(3)
    b_out[0], b_out[1], b_out[2] = bx, by, bz
    return q_out, b_out, o
