"""Compiled inner loop of the control law (numba). `controller.law` documents the maths.

Kept beside a readable formulation: `law.py` calls :func:`prioritised_step`; the tests hold it to
finite differences of the task functions.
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
):
    """Joint velocity (rad/s, controlled joints) of the three prioritised tasks; foot error (m)."""
    n = idx.size
    k = rows.size
    J1 = np.empty((6, n))
    for c in range(n):
        for r in range(6):
            J1[r, c] = J_foot_full[r, idx[c]]
    Jc = G @ J_com_full
    J2 = np.empty((k, n))
    e2 = np.empty(k)
    for r in range(k):
        e2[r] = v_xy[rows[r]]
        for c in range(n):
            J2[r, c] = Jc[rows[r], idx[c]]
    e1 = np.empty(6)
    e1[:3] = p_des - p_lf
    e1[3:] = _rot_error(R_des, R_lf)
    foot_err = np.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    e1 *= foot_gain
    # Priority 1: tiny damping keeps the pseudo-inverse defined when some foot directions are
    # out of reach of the controlled joints (frontal configuration).
    J1p = J1.T @ np.linalg.inv(J1 @ J1.T + 1e-10 * np.eye(6))
    N1 = np.eye(n) - J1p @ J1
    v1 = J1p @ e1
    # Priority 2: damped least squares in the null space of 1.
    J2N = J2 @ N1
    G2 = J2N @ J2N.T
    v2 = J2N.T @ np.linalg.solve(G2 + damping * damping * np.eye(k), e2 - J2 @ v1)
    # Priority 3: posture in the null space of 1 and 2.
    N12 = N1 - J2N.T @ np.linalg.inv(G2 + 1e-12 * np.eye(k)) @ J2N
    v3 = N12 @ (posture_gain * (q_ref - q_cmd))
    return v1 + v2 + v3, foot_err


# Parameter vector of law_cycle (LawConfig values and the cycle's dt).
P_COM_GAIN, P_FF, P_POSTURE_GAIN, P_FOOT_GAIN, P_DAMPING = 0, 1, 2, 3, 4
P_RATE_LIMIT, P_MAX_ERR, P_DT, P_TARGET_GIVEN, P_TX, P_TY = 5, 6, 7, 8, 9, 10
N_PARAMS = 11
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
    v, foot_err = prioritised_step(
        J_foot, J_com, G, idx, rows, p_lf, R_lf, p_lf_des, R_lf_des, v_xy, q_c, q_ref_c,
        prm[P_FOOT_GAIN], prm[P_POSTURE_GAIN], prm[P_DAMPING],
    )  # fmt: skip
    out[O_FOOT] = foot_err
    step_max = prm[P_RATE_LIMIT] * prm[P_DT]
    rate_limited = False
    clamped = False
    finite = True
    q_new = np.empty(n)
    for i in range(n):
        dq = v[i] * prm[P_DT]
        if abs(dq) > step_max:
            rate_limited = True
            dq = step_max if dq > 0 else -step_max
        x = q_c[i] + dq
        if x < lo[i] or x > hi[i]:
            clamped = True
            x = min(max(x, lo[i]), hi[i])
        if not np.isfinite(x):
            finite = False
        q_new[i] = x
    out[O_RATE] = 1.0 if rate_limited else 0.0
    out[O_CLAMP] = 1.0 if clamped else 0.0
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


@njit(cache=True)
def smooth_slope(raw, rates, slope_f, rate_f, prm, A0, A0_rate):
    """The slope the law uses (core.py documents why): slope_f += a (raw - slope_f), rate_f +=
    b (clip(rates) - rate_f), used = slope_f + tau rate_f; A0 = Rx Ry of used, A0_rate its
    derivative at rate_f. prm = (a, b, rate clip, tau, rate step clip). Each cycle's change of
    rate_f is clipped to prm[4] (a slew limit: the ramp's angular acceleration is bounded, a
    gyro spike is not). Returns used roll, pitch (rad)."""
    lim, slew = prm[2], prm[4]
    for i in range(2):
        slope_f[i] += prm[0] * (raw[i] - slope_f[i])
        r = min(max(rates[i], -lim), lim)
        d = prm[1] * (r - rate_f[i])
        rate_f[i] += min(max(d, -slew), slew)
    roll = slope_f[0] + prm[3] * rate_f[0]
    pitch = slope_f[1] + prm[3] * rate_f[1]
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
    return roll, pitch
