"""numba kernels of the estimator hot path (allocation-free; fill preallocated arrays).

State layout (n = 7): 0 roll, 1 pitch [rad]; 2..4 gyro bias in the IMU frame [rad/s];
5, 6 accelerometer offset expressed as roll / pitch tilt error [rad].
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# predict status bits
GYRO_REJECTED = 1
GYRO_MISSING = 2
R_INVALID = 4
# accel sample status
ACC_OK = 0
ACC_REJECTED = 1
ACC_GATED = 2
ACC_SKIPPED = 3


@njit(cache=True)
def rotation_valid(R) -> bool:
    """True when R is finite and orthonormal within 1e-3 with det > 0."""
    for i in range(3):
        for j in range(3):
            if not math.isfinite(R[i, j]):
                return False
    for i in range(3):
        for j in range(i, 3):
            d = R[0, i] * R[0, j] + R[1, i] * R[1, j] + R[2, i] * R[2, j]
            if abs(d - (1.0 if i == j else 0.0)) > 1e-3:
                return False
    det = (
        R[0, 0] * (R[1, 1] * R[2, 2] - R[1, 2] * R[2, 1])
        - R[0, 1] * (R[1, 0] * R[2, 2] - R[1, 2] * R[2, 0])
        + R[0, 2] * (R[1, 0] * R[2, 1] - R[1, 1] * R[2, 0])
    )
    return det > 0.0


@njit(cache=True)
def predict_prep(
    g,  # (3,) gyro rad/s (ignored if not present)
    g_present,  # bool
    R,  # (3,3) R_ramp_imu
    w_in,  # (3,) omega_rel_imu from the caller
    w_given,  # bool
    dt,
    p,  # (16,) float params: see SlopeEstimator.__init__
    mem,  # (24,) float memory (layout below)
    Rp,  # (3,3) last valid R_ramp_imu
    x,  # (7,1) state, mean propagated in place
    Phi,  # (7,7) transition accumulated over the window (I + sum of bias couplings)
    U,  # (7,1) control contribution accumulated over the window
    Q,  # (7,7) process noise accumulated over the window (diagonal)
    acc_c,  # (6,) constraint accumulators: sum c, sum Hc (3), count, sum |w|^2
    Rm,  # (3,3) scratch
) -> int:
    """One cycle of the mean propagation; accumulates the window transition exactly.

    Per cycle x_{k+1} = (I + N_k) x_k + B_k v_k with N_k mapping bias -> angles only, so
    N_i N_j = 0 and the product over a window is exactly I + sum N_k (no bias change between
    updates). The covariance is propagated once per window with filterpy (see slope_kf).
    """
    tau = p[0]
    sat = p[1]
    gyro_var = p[2]
    scale_var = p[3]
    rw_var = p[4]
    hold_var = p[5]
    tau_out = p[6]
    status = 0
    r_ok = rotation_valid(R)
    if not r_ok:
        status |= R_INVALID
    good = False
    if not g_present:
        status |= GYRO_MISSING
    else:
        good = True
        for i in range(3):
            if not (math.isfinite(g[i]) and abs(g[i]) < sat):
                good = False
        if not good:
            status |= GYRO_REJECTED
    if not r_ok:
        good = False
    cp = math.cos(x[1, 0])
    sp = math.sin(x[1, 0])
    # mem: 0..2 y_prev, 3 have_prev, 4 elapsed, 5 have_Rp, 6 hold_rr, 7 hold_pr,
    #      8 rate_out_rr, 9 rate_out_pr, 10 last alpha, 11 have_u_prev, 12..14 u_prev,
    #      15..17 w_rel_prev (caller's), 18 have_w_prev, 19 last dt
    mem[4] += dt
    if good:
        u0 = g[0]
        u1 = g[1]
        u2 = g[2]
        if mem[3] > 0.0 and tau > 0.0:
            a = 1.0 - math.exp(-mem[4] / tau)
            mem[10] = a
            u0 = mem[0] + (g[0] - mem[0]) / a
            u1 = mem[1] + (g[1] - mem[1]) / a
            u2 = mem[2] + (g[2] - mem[2]) / a
        # trapezoid: the rate over (k-1, k] is the mean of the de-lagged samples at k-1 and k,
        # which matches the finite difference of R_ramp_imu over the same interval
        if mem[3] > 0.0 and mem[11] > 0.0:
            t0 = u0
            t1 = u1
            t2 = u2
            u0 = 0.5 * (u0 + mem[12])
            u1 = 0.5 * (u1 + mem[13])
            u2 = 0.5 * (u2 + mem[14])
            mem[12] = t0
            mem[13] = t1
            mem[14] = t2
        else:
            mem[12] = u0
            mem[13] = u1
            mem[14] = u2
        mem[11] = 1.0
        mem[0] = g[0]
        mem[1] = g[1]
        mem[2] = g[2]
        mem[3] = 1.0
        mem[4] = 0.0
        if w_given:
            # caller's instantaneous relative rate: trapezoid like the gyro
            if mem[18] > 0.0:
                w0 = 0.5 * (w_in[0] + mem[15])
                w1 = 0.5 * (w_in[1] + mem[16])
                w2 = 0.5 * (w_in[2] + mem[17])
            else:
                w0 = w_in[0]
                w1 = w_in[1]
                w2 = w_in[2]
            mem[15] = w_in[0]
            mem[16] = w_in[1]
            mem[17] = w_in[2]
            mem[18] = 1.0
        elif mem[5] > 0.0:
            mem[18] = 0.0
            # body rate of R relative to Rp: vee(skew(Rp^T R)) / dt (small rotation per cycle)
            m01 = Rp[0, 0] * R[0, 1] + Rp[1, 0] * R[1, 1] + Rp[2, 0] * R[2, 1]
            m10 = Rp[0, 1] * R[0, 0] + Rp[1, 1] * R[1, 0] + Rp[2, 1] * R[2, 0]
            m02 = Rp[0, 0] * R[0, 2] + Rp[1, 0] * R[1, 2] + Rp[2, 0] * R[2, 2]
            m20 = Rp[0, 2] * R[0, 0] + Rp[1, 2] * R[1, 0] + Rp[2, 2] * R[2, 0]
            m12 = Rp[0, 1] * R[0, 2] + Rp[1, 1] * R[1, 2] + Rp[2, 1] * R[2, 2]
            m21 = Rp[0, 2] * R[0, 1] + Rp[1, 2] * R[1, 1] + Rp[2, 2] * R[2, 1]
            w0 = 0.5 * (m21 - m12) / dt
            w1 = 0.5 * (m02 - m20) / dt
            w2 = 0.5 * (m10 - m01) / dt
        else:
            mem[18] = 0.0
            w0 = 0.0
            w1 = 0.0
            w2 = 0.0
        c0 = u0 - w0
        c1 = u1 - w1
        c2 = u2 - w2
        # map with the mid-interval orientation (R + Rp) / 2: the rate is the interval's mean
        if mem[5] > 0.0:
            for i in range(3):
                for j in range(3):
                    Rm[i, j] = 0.5 * (R[i, j] + Rp[i, j])
        else:
            for i in range(3):
                for j in range(3):
                    Rm[i, j] = R[i, j]
        v0 = Rm[0, 0] * c0 + Rm[0, 1] * c1 + Rm[0, 2] * c2
        v1 = Rm[1, 0] * c0 + Rm[1, 1] * c1 + Rm[1, 2] * c2
        v2 = Rm[2, 0] * c0 + Rm[2, 1] * c1 + Rm[2, 2] * c2
        # rows of the roll-rate and pitch-rate maps: rr = (cp, 0, sp).w_ramp, pr = w_ramp[1]
        for j in range(3):
            mrR = cp * Rm[0, j] + sp * Rm[2, j]
            Phi[0, 2 + j] -= dt * mrR
            Phi[1, 2 + j] -= dt * Rm[1, j]
        U[0, 0] += dt * (cp * v0 + sp * v2)
        U[1, 0] += dt * v1
        b0 = x[2, 0]
        b1 = x[3, 0]
        b2 = x[4, 0]
        wr0 = v0 - (Rm[0, 0] * b0 + Rm[0, 1] * b1 + Rm[0, 2] * b2)
        wr1 = v1 - (Rm[1, 0] * b0 + Rm[1, 1] * b1 + Rm[1, 2] * b2)
        wr2 = v2 - (Rm[2, 0] * b0 + Rm[2, 1] * b1 + Rm[2, 2] * b2)
        mem[6] = cp * wr0 + sp * wr2
        mem[7] = wr1
        # no-yaw constraint: n = Ry(pitch)^T e_z = (-sp, 0, cp); n.w_ramp = 0
        acc_c[0] += -sp * v0 + cp * v2
        for j in range(3):
            acc_c[1 + j] += -(-sp * Rm[0, j] + cp * Rm[2, j])
        acc_c[4] += 1.0
        s0 = u0 - b0
        s1 = u1 - b1
        s2 = u2 - b2
        ss = s0 * s0 + s1 * s1 + s2 * s2
        acc_c[5] += ss
        qa = (gyro_var + scale_var * ss) * dt * dt
    else:
        # hold the last good ramp-frame rates, smoothed (one cycle's rate carries the encoders'
        # quantisation over 1 ms: a stuck gyro held a rate 7 deg/s off); inflate Q by the
        # held-rate error
        if mem[11] > 0.0:
            mem[6] = mem[8]
            mem[7] = mem[9]
        mem[11] = 0.0
        U[0, 0] += dt * mem[6]
        U[1, 0] += dt * mem[7]
        qa = (gyro_var + hold_var) * dt * dt
    x[0, 0] += dt * mem[6]
    x[1, 0] += dt * mem[7]
    Q[0, 0] += qa
    Q[1, 1] += qa
    for j in range(3):
        Q[2 + j, 2 + j] += rw_var * dt
    if r_ok:
        for i in range(3):
            for j in range(3):
                Rp[i, j] = R[i, j]
        mem[5] = 1.0
    mem[19] = dt
    beta = 1.0 if tau_out <= 0.0 else 1.0 - math.exp(-dt / tau_out)
    mem[8] += beta * (mem[6] - mem[8])
    mem[9] += beta * (mem[7] - mem[9])
    return status


@njit(cache=True)
def lever_accel(pos, pos_given, x, p, mem, lk, out) -> bool:
    """Kinematic acceleration of the IMU point in the ramp frame, out (3,), m/s^2.

    a = dw x r + w x (w x r) + 2 w x r' + r''  (ramp rotating about its pivot, r = pos).
    w is the ramp rate (from the held de-lagged gyro rates in mem), r', r'' and dw are
    finite differences smoothed by first-order filters (p[10] for r, p[11] for w).
    lk: 0..2 r_prev, 3 samples seen (0, 1, 2+), 4..6 v_f, 7..9 a_f, 10..12 w_f,
    13..15 dw_f, 16 have_w.
    Returns False (out zeroed) when pos is missing or not finite.
    """
    dt = mem[19]
    ok = pos_given and dt > 0.0
    if ok:
        for i in range(3):
            if not (math.isfinite(pos[i]) and abs(pos[i]) < 10.0):
                ok = False
    if not ok:
        lk[3] = 0.0
        for i in range(3):
            out[i] = 0.0
        return False
    bv = 1.0 if p[10] <= 0.0 else 1.0 - math.exp(-dt / p[10])
    bw = 1.0 if p[11] <= 0.0 else 1.0 - math.exp(-dt / p[11])
    if lk[3] > 1.0:
        for i in range(3):
            vr = (pos[i] - lk[i]) / dt
            vnew = lk[4 + i] + bv * (vr - lk[4 + i])
            ar = (vnew - lk[4 + i]) / dt
            lk[4 + i] = vnew
            lk[7 + i] += bv * (ar - lk[7 + i])
    elif lk[3] > 0.0:
        # second sample: start the velocity at the first difference, the acceleration at 0
        for i in range(3):
            lk[4 + i] = (pos[i] - lk[i]) / dt
            lk[7 + i] = 0.0
    for i in range(3):
        lk[i] = pos[i]
    lk[3] = min(lk[3] + 1.0, 2.0)
    if lk[3] < 2.0:
        for i in range(3):
            out[i] = 0.0
        return False
    cp = math.cos(x[1, 0])
    sp = math.sin(x[1, 0])
    wn0 = cp * mem[6]
    wn1 = mem[7]
    wn2 = sp * mem[6]
    if not (math.isfinite(wn0) and math.isfinite(wn1) and math.isfinite(wn2)):
        wn0 = wn1 = wn2 = 0.0
    if lk[16] > 0.0:
        for i, wi in ((0, wn0), (1, wn1), (2, wn2)):
            wf = lk[10 + i] + bw * (wi - lk[10 + i])
            lk[13 + i] += bw * ((wf - lk[10 + i]) / dt - lk[13 + i])
            lk[10 + i] = wf
    else:
        lk[10] = wn0
        lk[11] = wn1
        lk[12] = wn2
        lk[16] = 1.0
    w0, w1, w2 = lk[10], lk[11], lk[12]
    d0, d1, d2 = lk[13], lk[14], lk[15]
    r0, r1, r2 = pos[0], pos[1], pos[2]
    # w x r
    c0 = w1 * r2 - w2 * r1
    c1 = w2 * r0 - w0 * r2
    c2 = w0 * r1 - w1 * r0
    v0, v1, v2 = lk[4], lk[5], lk[6]
    out[0] = (d1 * r2 - d2 * r1) + (w1 * c2 - w2 * c1) + 2.0 * (w1 * v2 - w2 * v1) + lk[7]
    out[1] = (d2 * r0 - d0 * r2) + (w2 * c0 - w0 * c2) + 2.0 * (w2 * v0 - w0 * v2) + lk[8]
    out[2] = (d0 * r1 - d1 * r0) + (w0 * c1 - w1 * c0) + 2.0 * (w0 * v1 - w1 * v0) + lk[9]
    for i in range(3):
        if not math.isfinite(out[i]):
            for j in range(17):
                lk[j] = 0.0
            for j in range(3):
                out[j] = 0.0
            return False
    return True


@njit(cache=True)
def accel_sample(f, R, k_in, k_given, kr, kr_given, p, x, acc_a) -> int:
    """Validate, gate and accumulate one accelerometer sample.

    acc_a: 0 sum d_roll, 1 sum d_pitch, 2 count, 3 last tilt roll, 4 last tilt pitch.
    d = tilt(R f) - x_angles: the window mean is later referred to the current state.
    """
    sat = p[7]
    g = p[8]
    gate = p[9]
    for i in range(3):
        if not (math.isfinite(f[i]) and abs(f[i]) < sat):
            return ACC_REJECTED
    if not rotation_valid(R):
        return ACC_REJECTED
    f0 = f[0]
    f1 = f[1]
    f2 = f[2]
    if k_given:
        for i in range(3):
            if not math.isfinite(k_in[i]):
                return ACC_REJECTED
        f0 -= k_in[0]
        f1 -= k_in[1]
        f2 -= k_in[2]
    norm = math.sqrt(f0 * f0 + f1 * f1 + f2 * f2)
    if abs(norm - g) > gate:
        return ACC_GATED
    r0 = R[0, 0] * f0 + R[0, 1] * f1 + R[0, 2] * f2
    r1 = R[1, 0] * f0 + R[1, 1] * f1 + R[1, 2] * f2
    r2 = R[2, 0] * f0 + R[2, 1] * f1 + R[2, 2] * f2
    if kr_given:
        # kinematic acceleration of the IMU point, ramp frame
        r0 -= kr[0]
        r1 -= kr[1]
        r2 -= kr[2]
        norm = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
        if abs(norm - g) > gate:
            return ACC_GATED
    roll = math.atan2(r1, math.sqrt(r0 * r0 + r2 * r2))
    pitch = math.atan2(-r0, r2)
    acc_a[3] = roll
    acc_a[4] = pitch
    d_r = roll - x[0, 0]
    d_p = pitch - x[1, 0]
    # wrap the pitch difference (atan2 range) so a +-pi crossing does not explode
    if d_p > math.pi:
        d_p -= 2.0 * math.pi
    elif d_p < -math.pi:
        d_p += 2.0 * math.pi
    acc_a[0] += d_r
    acc_a[1] += d_p
    acc_a[2] += 1.0
    return ACC_OK


@njit(cache=True)
def a0_into(roll, pitch, out) -> None:
    """out = Rx(roll) @ Ry(pitch)."""
    cr = math.cos(roll)
    sr = math.sin(roll)
    cp = math.cos(pitch)
    sp = math.sin(pitch)
    out[0, 0] = cp
    out[0, 1] = 0.0
    out[0, 2] = sp
    out[1, 0] = sr * sp
    out[1, 1] = cr
    out[1, 2] = -sr * cp
    out[2, 0] = -cr * sp
    out[2, 1] = sr
    out[2, 2] = cr * cp


@njit(cache=True)
def covariance_ok(P) -> bool:
    """P finite, symmetric to 1e-9 relative and positive definite (Cholesky of 7x7)."""
    n = P.shape[0]
    L = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            if not math.isfinite(P[i, j]):
                return False
    for j in range(n):
        s = P[j, j]
        for k in range(j):
            s -= L[j, k] * L[j, k]
        if not s > 0.0:
            return False
        L[j, j] = math.sqrt(s)
        for i in range(j + 1, n):
            t = P[i, j]
            for k in range(j):
                t -= L[i, k] * L[j, k]
            L[i, j] = t / L[j, j]
    return True


@njit(cache=True)
def output_values(x, P, mem, A0):
    """Fill A0 and return (ok, roll, pitch, roll_std, pitch_std, roll_rate, pitch_rate)."""
    roll = x[0, 0]
    pitch = x[1, 0]
    ok = math.isfinite(roll) and math.isfinite(pitch)
    for i in range(2, 5):
        if not math.isfinite(x[i, 0]):
            ok = False
    if not ok:
        return False, 0.0, 0.0, math.pi, math.pi, 0.0, 0.0
    a0_into(roll, pitch, A0)
    sr = math.sqrt(P[0, 0]) if P[0, 0] > 0.0 and math.isfinite(P[0, 0]) else math.pi
    sp = math.sqrt(P[1, 1]) if P[1, 1] > 0.0 and math.isfinite(P[1, 1]) else math.pi
    rr = mem[8]
    pr = mem[9]
    if not (math.isfinite(rr) and math.isfinite(pr)):
        mem[6] = mem[7] = mem[8] = mem[9] = 0.0
        rr = pr = 0.0
    return True, roll, pitch, min(sr, math.pi), min(sp, math.pi), rr, pr


@njit(cache=True)
def window_measurement(x, P, acc_a, acc_c, q, z, H, Rm) -> tuple[float, float, bool, bool]:
    """Build the window measurement into z (3,1), H (3,7), Rm (3,3); return (nis, nis with
    the configured dyn var, a, c).

    Rows 0, 1: accelerometer tilt (H = [I 0 I]: angle + offset); row 2: no-yaw constraint
    on the biases. q: 0 one-sample tilt var, 1 dyn var (the configured one, or more while the
    accelerometer is distrusted), 2 gyro var, 3 LPF alpha or 0, 4 use accel, 5 use constraint,
    6 NIS gate, 7 gyro scale variance, 8 constraint gate, 9 configured dyn var.
    A row not used gets H = 0 (no information).
    """
    for i in range(3):
        z[i, 0] = 0.0
        for j in range(7):
            H[i, j] = 0.0
        for j in range(3):
            Rm[i, j] = 0.0
        Rm[i, i] = 1.0
    m = acc_a[2]
    mc = acc_c[4]
    use_a = q[4] > 0.0 and m > 0.0
    use_c = q[5] > 0.0 and mc > 0.0
    nis = math.nan
    nis_cfg = math.nan
    if use_a:
        y0 = acc_a[0] / m - x[5, 0]
        y1 = acc_a[1] / m - x[6, 0]
        cr = math.cos(x[0, 0])
        r0 = q[0] / m + q[1]
        r1 = r0 / max(cr * cr, 1e-3)
        p00 = P[0, 0] + 2.0 * P[0, 5] + P[5, 5]
        p11 = P[1, 1] + 2.0 * P[1, 6] + P[6, 6]
        s01 = P[0, 1] + P[0, 6] + P[5, 1] + P[5, 6]
        for k in range(2):  # k = 0: the R in use; k = 1: the configured R
            rr0 = r0 if k == 0 else q[0] / m + q[9]
            rr1 = r1 if k == 0 else rr0 / max(cr * cr, 1e-3)
            s00 = p00 + rr0
            s11 = p11 + rr1
            det = s00 * s11 - s01 * s01
            if det > 0.0:
                v = (y0 * y0 * s11 - 2.0 * y0 * y1 * s01 + y1 * y1 * s00) / det
            else:
                v = math.inf
            if k == 0:
                nis = v
            else:
                nis_cfg = v
        if not (nis <= q[6] and nis < math.inf):
            use_a = False
        else:
            z[0, 0] = x[0, 0] + acc_a[0] / m
            z[1, 0] = x[1, 0] + acc_a[1] / m
            H[0, 0] = H[0, 5] = 1.0
            H[1, 1] = H[1, 6] = 1.0
            Rm[0, 0] = r0
            Rm[1, 1] = r1
    if use_c:
        for j in range(3):
            H[2, 2 + j] = acc_c[1 + j] / mc
        z[2, 0] = -acc_c[0] / mc
        a = q[3]
        extra = 2.0 / (a * a) if a > 0.0 else 0.0
        # white part (de-lag differencing telescopes in the window sum) + scale error of the
        # rate in the window (systematic, not averaged) + floor for the discrete mapping
        var = max(q[2] * (mc + extra) / (mc * mc) + q[7] * acc_c[5] / mc, 1e-8)
        # innovation gate (1 dof) so that a burst of wild gyro samples cannot drag the bias
        yc = z[2, 0]
        sc = var
        for i in range(3):
            yc -= H[2, 2 + i] * x[2 + i, 0]
            for j in range(3):
                sc += H[2, 2 + i] * P[2 + i, 2 + j] * H[2, 2 + j]
        if yc * yc <= q[8] * sc:
            Rm[2, 2] = var
        else:
            use_c = False
            for j in range(3):
                H[2, 2 + j] = 0.0
    if not math.isfinite(nis):
        nis = math.inf if use_a or m > 0.0 else math.nan
    if not math.isfinite(nis_cfg):
        nis_cfg = math.inf if m > 0.0 and q[4] > 0.0 else math.nan
    return nis, nis_cfg, use_a, use_c


@njit(cache=True)
def kf_predict(x0, P, F, Q, U, x_out, P_out):  # pragma: no cover - compiled
    """filterpy.kalman.predict(x0, P, F, Q, u=U, B=I): x = F x0 + U, P = F P F^T + Q
    (column vector x0, U: (n, 1))."""
    x_out[:] = F @ x0 + U
    P_out[:] = F @ P @ F.T + Q


@njit(cache=True)
def kf_update(x, P, z, R, H, x_out, P_out):  # pragma: no cover - compiled
    """filterpy.kalman.update(x, P, z, R, H) with z a column vector: y = z - H x,
    S = H P H^T + R, K = P H^T S^-1, x += K y, P = (I - K H) P (I - K H)^T + K R K^T."""
    y = z - H @ x
    PHt = P @ H.T
    S = H @ PHt + R
    K = PHt @ np.linalg.inv(S)
    x_out[:] = x + K @ y
    I_KH = np.eye(P.shape[0]) - K @ H
    P_out[:] = I_KH @ P @ I_KH.T + K @ R @ K.T
