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

State: ``q`` and ``b`` in :class:`ObserverState`, the rest in ``aux`` (see
``AUX_*`` below).  If the caller hands a ``q`` other than the last one
returned (a reset, the replay's TRIAD start), the filter restarts from it:
``q_I = q``, ``delta = 1``, the low pass primed with the current sample.
"""
from __future__ import annotations

import math

import numpy as np

from flightmath._jit import njit
from flightmath.quaternion import from_rotvec, integrate, mul, normalize, rotate, rotate_inv
from flightmath.vectors import cross, dot, norm

_E3 = np.array([0.0, 0.0, 1.0])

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


@njit(cache=True)
def _angle_axis_to(u, target):
    """Rotation vector of the smallest rotation taking unit ``u`` onto unit ``target``."""
    c = cross(u, target)
    s = norm(c)
    cosang = dot(u, target)
    if s < 1e-12:
        if cosang > 0.0:
            return np.zeros(3)
        # antiparallel: any horizontal axis will do; take one orthogonal to u
        axis = cross(u, np.array([1.0, 0.0, 0.0]))
        if norm(axis) < 1e-6:
            axis = cross(u, np.array([0.0, 1.0, 0.0]))
        return axis / norm(axis) * math.pi
    return c / s * math.atan2(s, cosang)


@njit(cache=True)
def robust_step(q, bias, aux, gyro, accel, mag, m_ref, v_ref, dt,
                tau_acc, tau_mag, tau_bias, bias_clip,
                rest_gyro_th, rest_acc_th, rest_min_s, tau_rest, tau_rest_lp,
                mag_norm_tol, mag_dip_tol, mag_settle_s, mag_ref_tau, mag_new_s, mag_new_min_gyro, bias_max_rate):
    """One update; returns ``(q, bias, aux)`` (new arrays, inputs untouched)."""
    aux = aux.copy()
    b = bias.copy()
    restart = False
    for i in range(4):
        if not (aux[AUX_QOUT + i] == q[i]):  # NaN (fresh aux) or a q set from outside
            restart = True
    if restart:
        aux[AUX_QI:AUX_QI + 4] = q
        aux[AUX_DELTA:AUX_DELTA + 4] = np.array([1.0, 0.0, 0.0, 0.0])
        # Butterworth states at steady state for the input a_i0 (DC gain 1):
        # w1 = (1 - b0) x, w2 = (b2 - a2) x; with b2 = b0 these need this dt's coefficients.
        a_i0 = rotate(q, accel)
        kk0 = math.tan(math.sqrt(2.0) / (2.0 * tau_acc) * dt)
        nrm0 = 1.0 / (1.0 + math.sqrt(2.0) * kk0 + kk0 * kk0)
        b00 = kk0 * kk0 * nrm0
        a20 = (1.0 - math.sqrt(2.0) * kk0 + kk0 * kk0) * nrm0
        aux[AUX_S:AUX_S + 3] = (1.0 - b00) * a_i0
        aux[AUX_F:AUX_F + 3] = (b00 - a20) * a_i0
        aux[AUX_INIT_N] = 1.0           # start-up phase: S holds the running mean
        aux[AUX_INIT_T] = 0.0
        aux[AUX_MAG_N] = 0.0
        aux[AUX_S:AUX_S + 3] = a_i0
        aux[AUX_GLP:AUX_GLP + 3] = gyro
        aux[AUX_ALP:AUX_ALP + 3] = accel
        aux[AUX_REST_T] = 0.0
        aux[AUX_MAG_T] = mag_settle_s  # trust the reference from the start
        ref_norm0 = norm(m_ref)
        aux[AUX_REF_N] = ref_norm0
        aux[AUX_REF_DIP] = math.asin(min(1.0, max(-1.0, m_ref[2] / ref_norm0)))
        aux[AUX_CAND_T] = 0.0
        aux[AUX_MAG_SEEN] = 0.0
    q_i = aux[AUX_QI:AUX_QI + 4].copy()
    delta = aux[AUX_DELTA:AUX_DELTA + 4].copy()

    # --- rest detection (before the bias is used, so a rest sample corrects at once)
    a_lp = 1.0 - math.exp(-dt / tau_rest_lp)
    glp = aux[AUX_GLP:AUX_GLP + 3] + a_lp * (gyro - aux[AUX_GLP:AUX_GLP + 3])
    alp = aux[AUX_ALP:AUX_ALP + 3] + a_lp * (accel - aux[AUX_ALP:AUX_ALP + 3])
    aux[AUX_GLP:AUX_GLP + 3] = glp
    aux[AUX_ALP:AUX_ALP + 3] = alp
    still = (norm(gyro - glp) < rest_gyro_th and norm(accel - alp) < rest_acc_th
             and norm(glp) < bias_clip + rest_gyro_th)
    aux[AUX_REST_T] = aux[AUX_REST_T] + dt if still else 0.0
    at_rest = aux[AUX_REST_T] >= rest_min_s
    aux[AUX_REST] = 1.0 if at_rest else 0.0
    if at_rest:
        b = b + (1.0 - math.exp(-dt / tau_rest)) * (glp - b)

    # --- gyro strapdown in I (4.5)-(4.6)
    q_i = integrate(q_i, gyro - b, dt)

    # --- specific force low-passed in I: 2nd-order Butterworth, f_c = sqrt(2)/(2 pi tau_acc)
    # (VQF's choice: the same mean delay tau_acc as a first-order filter, but -40 dB/decade).
    # Bilinear transform with prewarping, coefficients from this step's dt (irregular dt ok);
    # direct form II transposed, states w1 = aux[S], w2 = aux[F].
    kk = math.tan(math.pi * (math.sqrt(2.0) / (2.0 * math.pi * tau_acc)) * dt)
    nrm = 1.0 / (1.0 + math.sqrt(2.0) * kk + kk * kk)
    b0 = kk * kk * nrm
    a1 = 2.0 * (kk * kk - 1.0) * nrm
    a2 = (1.0 - math.sqrt(2.0) * kk + kk * kk) * nrm
    a_i = rotate(q_i, accel)
    if aux[AUX_INIT_N] > 0.0:
        # Start-up (as VQF does): for the first tau_acc the output is the running mean of
        # the samples since the restart -- a filter primed with one sample would carry that
        # sample's linear acceleration for seconds -- then the Butterworth starts from it.
        n_init = aux[AUX_INIT_N] + 1.0
        f = aux[AUX_S:AUX_S + 3] + (a_i - aux[AUX_S:AUX_S + 3]) / n_init
        aux[AUX_INIT_N] = n_init
        aux[AUX_INIT_T] += dt
        if aux[AUX_INIT_T] >= tau_acc:
            aux[AUX_INIT_N] = 0.0
            aux[AUX_S:AUX_S + 3] = (1.0 - b0) * f   # steady state for the input f
            aux[AUX_F:AUX_F + 3] = (b0 - a2) * f
        else:
            aux[AUX_S:AUX_S + 3] = f
    else:
        w1 = aux[AUX_S:AUX_S + 3]
        w2 = aux[AUX_F:AUX_F + 3]
        f = b0 * a_i + w1
        aux[AUX_S:AUX_S + 3] = 2.0 * b0 * a_i - a1 * f + w2
        aux[AUX_F:AUX_F + 3] = b0 * a_i - a2 * f

    # --- inclination: rotate the filtered "down" onto e3 (axis horizontal: no heading change)
    theta = np.zeros(3)
    f_n = rotate(delta, f)
    fn = norm(f_n)
    if fn > 1e-6:
        th_inc = _angle_axis_to(-f_n / fn, _E3)
        delta = normalize(mul(from_rotvec(th_inc), delta))
        theta = theta + th_inc

    # --- heading from the field's horizontal part, about e3 only (conditioning)
    q_est = normalize(mul(delta, q_i))
    m_norm = norm(mag)
    mag_dist = True
    if m_norm > 1e-9:
        m_n = rotate(q_est, mag)
        dip = math.asin(min(1.0, max(-1.0, m_n[2] / m_norm)))
        ref_norm, dip_ref = aux[AUX_REF_N], aux[AUX_REF_DIP]
        mag_dist = (abs(m_norm / ref_norm - 1.0) > mag_norm_tol) or (abs(dip - dip_ref) > mag_dip_tol)
        if mag_dist:
            # a steady new field? (candidate tracked with the same tolerances)
            cn, cd = aux[AUX_CAND_N], aux[AUX_CAND_DIP]
            if aux[AUX_CAND_T] > 0.0 and abs(m_norm / cn - 1.0) <= mag_norm_tol \
                    and abs(dip - cd) <= mag_dip_tol:
                if norm(gyro - b) > mag_new_min_gyro:
                    aux[AUX_CAND_T] += dt
                k_c = 1.0 - math.exp(-dt / 1.0)
                aux[AUX_CAND_N] = cn + k_c * (m_norm - cn)
                aux[AUX_CAND_DIP] = cd + k_c * (dip - cd)
            else:
                aux[AUX_CAND_N], aux[AUX_CAND_DIP], aux[AUX_CAND_T] = m_norm, dip, 1e-9
            need = mag_new_s if aux[AUX_MAG_SEEN] > 0.5 else 0.25 * mag_new_s
            if aux[AUX_CAND_T] >= need:
                aux[AUX_REF_N], aux[AUX_REF_DIP] = aux[AUX_CAND_N], aux[AUX_CAND_DIP]
                aux[AUX_CAND_T] = 0.0
                mag_dist = False
        else:
            aux[AUX_CAND_T] = 0.0
            k_r = 1.0 - math.exp(-dt / mag_ref_tau)
            aux[AUX_REF_N] = ref_norm + k_r * (m_norm - ref_norm)
            aux[AUX_REF_DIP] = dip_ref + k_r * (dip - dip_ref)
        h0, h1 = m_n[0], m_n[1]
        if mag_dist or math.hypot(h0, h1) < 1e-9:
            aux[AUX_MAG_T] = 0.0
        else:
            aux[AUX_MAG_T] += dt
            aux[AUX_MAG_SEEN] = 1.0
            if aux[AUX_MAG_T] >= mag_settle_s:
                # psi: angle about +e3 (down) from the measured horizontal h to v_I
                psi = math.atan2(h0 * v_ref[1] - h1 * v_ref[0], h0 * v_ref[0] + h1 * v_ref[1])
                # start-up: gain 1/n (the running mean of the first headings) until the
                # steady gain is larger, so a poor initial heading is gone in seconds
                aux[AUX_MAG_N] += 1.0
                k_m = max(1.0 - math.exp(-dt / tau_mag), 1.0 / aux[AUX_MAG_N])
                th_h = np.array([0.0, 0.0, k_m * psi])
                delta = normalize(mul(from_rotvec(th_h), delta))
                theta = theta + th_h
                q_est = normalize(mul(delta, q_i))
    aux[AUX_MAGDIST] = 1.0 if mag_dist else 0.0

    # --- bias in motion: the corrections are what the bias error made necessary
    # Not during start-up (its corrections remove the initial error, not a drift), and a
    # correction faster than the largest admitted bias is clipped: it is not bias evidence.
    if not at_rest and aux[AUX_INIT_N] == 0.0 and norm(gyro - b) < bias_max_rate:
        th_b = rotate_inv(q_est, theta)
        nth = norm(th_b)
        if nth > bias_clip * dt:
            th_b = th_b * (bias_clip * dt / nth)
        b = b - th_b / tau_bias
    nb = norm(b)
    if nb > bias_clip:
        b = b * (bias_clip / nb)

    aux[AUX_QI:AUX_QI + 4] = q_i
    aux[AUX_DELTA:AUX_DELTA + 4] = delta
    aux[AUX_QOUT:AUX_QOUT + 4] = q_est
    return q_est, b, aux
