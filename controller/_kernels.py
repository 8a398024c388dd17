"""Compiled inner loop of the control law (numba). `controller.law` documents the maths.

Kept beside a readable formulation: `law.py` calls :func:`prioritised_step` and spells the
limit handling of :func:`limited_step` out in numpy; the tests hold them to finite differences of
the task functions and to each other.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sesc._kernels import LEVEL_COM, LEVEL_JAC, frame, update


@njit(cache=True)
def _rot_error(R_des, R):
    E = R_des @ R.T
    out = np.empty(3)
    out[0] = 0.5 * (E[2, 1] - E[1, 2])
    out[1] = 0.5 * (E[0, 2] - E[2, 0])
    out[2] = 0.5 * (E[1, 0] - E[0, 1])
    return out


@njit(cache=True)
def prioritised_step(
    J_foot_full,  # (6, n_full) left-sole Jacobian, root frame
    J_com_full,  # (3, n_full) CoM Jacobian, root frame
    G,  # (3, 3) root -> gravity frame
    idx,  # (n,) controlled joint indices
    rows,  # (k,) horizontal rows of the projected CoM task (0 = x, 1 = y)
    p_lf,
    R_lf,
    p_des,
    R_des,
    v_xy,  # (2,) wanted CoM projection velocity (gain * error + feed-forward), gravity frame, m/s
    q_cmd,  # (n,) current commanded posture of the controlled joints
    q_ref,  # (n,) posture-task reference
    foot_gain,
    posture_gain,
    damping,
    free,  # (n,) bool: joints the tasks may move; the others move at v_fixed
    v_fixed,  # (n,) rad/s of the joints that are not free (ignored where free)
):
    """Joint velocity (rad/s, controlled joints) of the three prioritised tasks; foot error (m).

    Joints that are not ``free`` move at their ``v_fixed`` (a joint held at its limit); the
    tasks are solved with the free joints for what those leave over."""
    n = idx.size
    k = rows.size
    J1 = np.zeros((6, n))
    Jc = G @ J_com_full
    J2 = np.zeros((k, n))
    e2 = np.empty(k)
    e1 = np.empty(6)
    e1[:3] = p_des - p_lf
    e1[3:] = _rot_error(R_des, R_lf)
    foot_err = np.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    e1 *= foot_gain
    for r in range(k):
        e2[r] = v_xy[rows[r]]
    vf = np.zeros(n)
    for c in range(n):
        if free[c]:
            for r in range(6):
                J1[r, c] = J_foot_full[r, idx[c]]
            for r in range(k):
                J2[r, c] = Jc[rows[r], idx[c]]
        else:  # its motion is given: the tasks get what it leaves over
            vf[c] = v_fixed[c]
            for r in range(6):
                e1[r] -= J_foot_full[r, idx[c]] * vf[c]
            for r in range(k):
                e2[r] -= Jc[rows[r], idx[c]] * vf[c]
    # Priority 1: tiny damping keeps the pseudo-inverse defined when some foot directions are
    # out of reach of the controlled joints (frontal configuration).
    J1p = J1.T @ np.linalg.inv(J1 @ J1.T + 1e-10 * np.eye(6))
    N1 = np.eye(n) - J1p @ J1
    v1 = J1p @ e1
    # Priority 2: damped least squares in the null space of 1.
    J2N = J2 @ N1
    G2 = J2N @ J2N.T
    v2 = J2N.T @ np.linalg.solve(G2 + damping * damping * np.eye(k), e2 - J2 @ v1)
    # Priority 3: posture in the null space of 1 and 2 (free joints only).
    N12 = N1 - J2N.T @ np.linalg.inv(G2 + 1e-12 * np.eye(k)) @ J2N
    pe = np.zeros(n)
    for c in range(n):
        if free[c]:
            pe[c] = posture_gain * (q_ref[c] - q_cmd[c])
    v3 = N12 @ pe
    v = v1 + v2 + v3
    for c in range(n):
        if not free[c]:
            v[c] = vf[c]
    return v, foot_err


@njit(cache=True)
def limited_step(
    J_foot_full, J_com_full, G, idx, rows, p_lf, R_lf, p_des, R_des, v_xy, q_cmd, q_ref,
    foot_gain, posture_gain, damping, lo, hi, dt, step_max, approach_s,
):  # fmt: skip
    """:func:`prioritised_step` with the joint and rate limits kept inside the task hierarchy.

    A joint may approach a limit at most at (distance to it) / approach_s (a velocity damper:
    it slows down exponentially instead of stopping dead at the limit, which would jerk the
    body); one that would go faster is held at that speed and the tasks are solved again
    without it, so the other joints keep the closed chain of the feet and take over the CoM
    task (the saturation-in-the-null-space idea of Flacco, De Luca and Khatib, ICRA 2012);
    clipping the solution joint by joint instead breaks the foot task and the legs fight.
    approach_s <= dt: the joint moves onto the limit in one step. The rate limit scales the
    whole step (same direction). Returns (new posture of the controlled joints, foot error m,
    rate limited, limit held)."""
    n = idx.size
    free = np.ones(n, dtype=np.bool_)
    v_fixed = np.zeros(n)
    held = False
    v, foot_err = prioritised_step(
        J_foot_full, J_com_full, G, idx, rows, p_lf, R_lf, p_des, R_des, v_xy, q_cmd, q_ref,
        foot_gain, posture_gain, damping, free, v_fixed,
    )  # fmt: skip
    tau = max(approach_s, dt)
    for _ in range(n):
        worst, over = -1, 0.0
        for c in range(n):
            if free[c]:
                d = max((lo[c] - q_cmd[c]) / tau - v[c], v[c] - (hi[c] - q_cmd[c]) / tau)
                if d > over:
                    worst, over = c, d
        if worst < 0:
            break
        held = True
        free[worst] = False
        v_lo = (lo[worst] - q_cmd[worst]) / tau
        v_fixed[worst] = v_lo if v[worst] < v_lo else (hi[worst] - q_cmd[worst]) / tau
        v, foot_err = prioritised_step(
            J_foot_full, J_com_full, G, idx, rows, p_lf, R_lf, p_des, R_des, v_xy, q_cmd,
            q_ref, foot_gain, posture_gain, damping, free, v_fixed,
        )  # fmt: skip
    peak = 0.0
    for c in range(n):
        peak = max(peak, abs(v[c]) * dt)
    scale = 1.0
    if peak > step_max:
        scale = step_max / peak
    q_new = np.empty(n)
    for c in range(n):
        x = q_cmd[c] + scale * v[c] * dt
        if x < lo[c] or x > hi[c]:  # only from a start outside the limits, or rounding
            held = True
            x = min(max(x, lo[c]), hi[c])
        q_new[c] = x
    return q_new, foot_err, scale < 1.0, held


# Parameter vector of law_cycle (LawConfig values and the cycle's dt).
P_COM_GAIN, P_FF, P_POSTURE_GAIN, P_FOOT_GAIN, P_DAMPING = 0, 1, 2, 3, 4
P_RATE_LIMIT, P_MAX_ERR, P_DT, P_TARGET_GIVEN, P_TX, P_TY = 5, 6, 7, 8, 9, 10
P_LIMIT_TAU = 11
N_PARAMS = 12
# Output vector: target (2), measured projection (2), foot error, rate limited, clamped.
O_TARGET, O_COM, O_FOOT, O_RATE, O_CLAMP, N_OUT = 0, 2, 4, 5, 6, 7


@njit(cache=True)
def law_cycle(
    com_root,  # (3,) measured CoM, root (right sole) frame, m
    q_cmd,  # (n_full,) commanded posture, updated in place
    A0,  # (3, 3) ramp -> gravity
    A0_rate,  # (3, 3) dA0/dt, 1/s
    R_ramp_foot,  # (3, 3) root -> ramp
    p_lf_des,
    R_lf_des,
    idx,
    rows,
    q_ref_c,  # (n,) posture reference of the controlled joints
    mf,
    ff,
    buf,  # Data buffer for the commanded posture
    lay,  # (4,) offsets of J, fR, fp, fJ in buf
    lfoot,
    prm,  # (N_PARAMS,)
    lo,
    hi,
    out,  # (N_OUT,)
):
    """One cycle of ComProjectionLaw.step (law.py documents the maths) in one compiled call.

    Returns 0, or a sesc kernel error code (the commanded posture is then unchanged)."""
    nq = q_cmd.shape[0]
    G = A0 @ R_ramp_foot
    com_g = G @ com_root
    mid = 0.5 * p_lf_des
    if prm[P_TARGET_GIVEN] > 0.0:
        tx, ty = prm[P_TX], prm[P_TY]
    else:
        t = A0 @ (R_ramp_foot @ mid)
        tx, ty = t[0], t[1]
    ex, ey = tx - com_g[0], ty - com_g[1]
    out[O_TARGET], out[O_TARGET + 1] = tx, ty
    out[O_COM], out[O_COM + 1] = com_g[0], com_g[1]
    n_err = np.sqrt(ex * ex + ey * ey)
    if n_err > prm[P_MAX_ERR]:
        s = prm[P_MAX_ERR] / n_err
        ex *= s
        ey *= s
    v_xy = np.empty(2)
    v_xy[0] = prm[P_COM_GAIN] * ex
    v_xy[1] = prm[P_COM_GAIN] * ey
    if prm[P_FF] > 0.0:
        f = A0_rate @ (R_ramp_foot @ (mid - com_root))
        v_xy[0] += f[0]
        v_xy[1] += f[1]
    eye = np.eye(3)
    code = update(q_cmd, eye, mf, buf, LEVEL_COM | LEVEL_JAC)
    if code:
        return code
    code = frame(mf, ff, buf, lfoot, True)
    if code:
        return code
    o_j, o_fr, o_fp, o_fj = lay[0], lay[1], lay[2], lay[3]
    J_com = np.empty((3, nq))
    J_foot = np.empty((6, nq))
    for c in range(nq):
        for r in range(3):
            J_com[r, c] = buf[o_j + r * nq + c]
        for r in range(6):
            J_foot[r, c] = buf[o_fj + r * nq + c]
    R_lf = np.empty((3, 3))
    p_lf = np.empty(3)
    for r in range(3):
        p_lf[r] = buf[o_fp + 3 * lfoot + r]
        for c in range(3):
            R_lf[r, c] = buf[o_fr + 9 * lfoot + 3 * r + c]
    n = idx.size
    q_c = np.empty(n)
    for i in range(n):
        q_c[i] = q_cmd[idx[i]]
    q_new, foot_err, rate_limited, held = limited_step(
        J_foot, J_com, G, idx, rows, p_lf, R_lf, p_lf_des, R_lf_des, v_xy, q_c, q_ref_c,
        prm[P_FOOT_GAIN], prm[P_POSTURE_GAIN], prm[P_DAMPING], lo, hi, prm[P_DT],
        prm[P_RATE_LIMIT] * prm[P_DT], prm[P_LIMIT_TAU],
    )  # fmt: skip
    out[O_FOOT] = foot_err
    out[O_RATE] = 1.0 if rate_limited else 0.0
    out[O_CLAMP] = 1.0 if held else 0.0
    finite = True
    for i in range(n):
        if not np.isfinite(q_new[i]):
            finite = False
    if finite:
        for i in range(n):
            q_cmd[idx[i]] = q_new[i]
    return 0


@njit(cache=True)
def imu_in_ramp(R_foot_imu, p_foot_chest, R_ramp_foot, imu_offset, pivot, R_out, p_out):
    """IMU orientation in the ramp frame, and its position from the ramp's tilt pivot (ramp
    frame, m): R_out = R_ramp_foot R_foot_imu, p_out = R_ramp_foot (p + R_foot_imu o - pivot)."""
    R_out[:, :] = R_ramp_foot @ R_foot_imu
    p_out[:] = R_ramp_foot @ (p_foot_chest + R_foot_imu @ imu_offset - pivot)


# Parameter vector of smooth_slope (CoreConfig values).
S_SLOPE_TAU, S_FF_TAU, S_RATE_MAX, S_LEAD_TAU, S_SLEW = range(5)
S_ROCK_RATE, S_ROCK_HOLD, S_ROCK_TAU, S_ROCK_NIS = range(5, 9)
N_SMOOTH = 9
# Detector state of smooth_slope: reference rate (2), rocking time left (s), started.
D_REF, D_LEFT, D_STARTED, N_DET = 0, 2, 3, 4


@njit(cache=True)
def smooth_slope(raw, rates, slope_f, rate_f, det, prm, dt, nis, A0, A0_rate):
    """The slope the law uses (core.py documents why) over an elapsed ``dt`` (s).

    slope_f += a (raw - slope_f), a = dt / (slope_tau + dt); the feed-forward rate rate_f +=
    b (clip(rates) - rate_f), b = dt / (ff_tau + dt), its change clipped to slew * dt (a slew
    limit: the ramp's angular acceleration is bounded, a gyro spike is not); used = slope_f +
    lead_tau rate_f; A0 = Rx Ry of used, A0_rate its derivative at rate_f.

    Rocking detector: the robot rocking on its soles turns the estimated slope rate (the gyro
    minus the joints' rotation) into an oscillation no ramp makes, and the accelerometer
    disagrees with it. det[D_REF] follows the clipped rates with a first-order filter
    (prm[S_ROCK_TAU]); a cycle whose rate leaves it by more than prm[S_ROCK_RATE] (rad/s)
    while the estimator's last window NIS ``nis`` exceeds prm[S_ROCK_NIS] (inf: its samples
    failed the norm gate; nan: no evidence) starts (or extends) a rocking window of
    prm[S_ROCK_HOLD] seconds, during which rate_f is held: the feed-forward keeps the ramp's
    rate from before the rocking instead of feeding the rocking back. A fast ramp moves the
    rate as much, but the accelerometer agrees (its lever-arm accelerations are modelled).
    Returns (used roll, used pitch, rocking)."""
    lim = prm[S_RATE_MAX]
    a = dt / (prm[S_SLOPE_TAU] + dt) if prm[S_SLOPE_TAU] > 0.0 else 1.0
    b = dt / (prm[S_FF_TAU] + dt) if prm[S_FF_TAU] > 0.0 else 1.0
    c = dt / (prm[S_ROCK_TAU] + dt) if prm[S_ROCK_TAU] > 0.0 else 1.0
    slew = prm[S_SLEW] * dt
    if det[D_STARTED] == 0.0:
        det[D_REF] = min(max(rates[0], -lim), lim)
        det[D_REF + 1] = min(max(rates[1], -lim), lim)
        det[D_STARTED] = 1.0
    off = 0.0
    for i in range(2):
        r = min(max(rates[i], -lim), lim)
        off = max(off, abs(r - det[D_REF + i]))
        det[D_REF + i] += c * (r - det[D_REF + i])
    if prm[S_ROCK_RATE] > 0.0 and off > prm[S_ROCK_RATE] and nis > prm[S_ROCK_NIS]:
        det[D_LEFT] = prm[S_ROCK_HOLD]
    else:
        det[D_LEFT] = max(det[D_LEFT] - dt, 0.0)
    rocking = det[D_LEFT] > 0.0
    for i in range(2):
        slope_f[i] += a * (raw[i] - slope_f[i])
        if not rocking:
            r = min(max(rates[i], -lim), lim)
            d = b * (r - rate_f[i])
            rate_f[i] += min(max(d, -slew), slew)
    roll = slope_f[0] + prm[S_LEAD_TAU] * rate_f[0]
    pitch = slope_f[1] + prm[S_LEAD_TAU] * rate_f[1]
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    # A0 = Rx(roll) Ry(pitch)
    A0[0, 0], A0[0, 1], A0[0, 2] = cp, 0.0, sp
    A0[1, 0], A0[1, 1], A0[1, 2] = sr * sp, cr, -sr * cp
    A0[2, 0], A0[2, 1], A0[2, 2] = -cr * sp, sr, cr * cp
    # dA0/dt = roll' dRx/droll Ry + pitch' Rx dRy/dpitch
    wr, wp = rate_f[0], rate_f[1]
    A0_rate[0, 0], A0_rate[0, 1], A0_rate[0, 2] = -wp * sp, 0.0, wp * cp
    A0_rate[1, 0] = wr * cr * sp + wp * sr * cp
    A0_rate[1, 1] = -wr * sr
    A0_rate[1, 2] = -wr * cr * cp + wp * sr * sp
    A0_rate[2, 0] = wr * sr * sp - wp * cr * cp
    A0_rate[2, 1] = wr * cr
    A0_rate[2, 2] = -wr * sr * cp - wp * cr * sp
    return roll, pitch, rocking
