"""Compiled per-cycle models of the emulator (numba). The Python models are their reference:
`robot_emu.sensors` documents the maths, and the tests hold the two equal bit for bit.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from sesc._kernels import LEVEL_BASE, LEVEL_COM
from sesc._kernels import update as _sesc_update

# SensorSuite parameter vector (float64) layout
P_CPR, P_G_ALPHA, P_G_RW, P_G_Q, P_G_SIGMA, P_G_SAT = range(6)
P_A_ALPHA, P_A_Q, P_A_SIGMA, P_A_SAT, P_F_SIGMA, P_F_Q, P_F_SAT = range(6, 13)
N_PARAMS = 13
# output vector (int64): encoders, gyro, accel, FSR
N_ENC, N_FSR = 21, 8
O_GYRO = N_ENC
O_ACCEL = O_GYRO + 3
O_FSR = O_ACCEL + 3
N_OUT = O_FSR + N_FSR


@njit(cache=True)
def _round_sat(x, sat):  # pragma: no cover - compiled
    c = np.rint(x)  # half to even, as Python's round
    if c > sat:
        return sat
    if c < -sat:
        return -sat
    return c


@njit(cache=True)
def sample_sensors(
    q_rad, gyro_true, accel_true, fsr_true, par, g_bias, g_scale, g_y, a_off, a_y, ng, na, nf, out
):  # pragma: no cover - compiled
    """One sample of the four stock models (sensors.Encoders, Gyro, Accelerometer,
    FootForceSensors) into `out` (int64, N_OUT): same operations in the same order.

    q_rad (21,) rad; gyro_true (3,) rad/s, accel_true (3,) m/s^2 (IMU frame); fsr_true (8,) N;
    g_bias, g_y, a_y: model state, updated in place; ng (6,), na (3,), nf (8,): this cycle's
    standard normal draws of each model's stream.
    """
    cpr = par[P_CPR]
    for i in range(N_ENC):
        out[i] = np.int64(np.rint(q_rad[i] * cpr))
    alpha, rw, q, sigma, sat = par[P_G_ALPHA], par[P_G_RW], par[P_G_Q], par[P_G_SIGMA], par[P_G_SAT]
    for i in range(3):
        g_bias[i] += rw * ng[i]
        x = g_scale[i] * gyro_true[i] + g_bias[i]
        g_y[i] += alpha * (x - g_y[i])
        out[O_GYRO + i] = np.int64(_round_sat(g_y[i] / q + sigma * ng[3 + i], sat))
    alpha, q, sigma, sat = par[P_A_ALPHA], par[P_A_Q], par[P_A_SIGMA], par[P_A_SAT]
    for i in range(3):
        a_y[i] += alpha * (accel_true[i] + a_off[i] - a_y[i])
        out[O_ACCEL + i] = np.int64(_round_sat(a_y[i] / q + sigma * na[i], sat))
    sigma, q, sat = par[P_F_SIGMA], par[P_F_Q], par[P_F_SAT]
    for i in range(N_FSR):
        k = np.rint((fsr_true[i] + sigma * nf[i]) / q)
        out[O_FSR + i] = 0 if k < 0 else (np.int64(sat) if k > sat else np.int64(k))


@njit(cache=True)
def command_targets(
    q_counts, bus_idx, counts_per_rad, base_rad, lo, hi, target
):  # pragma: no cover
    """ServoBank.command of a bus command: `target` (21,) = `base_rad` with the profile's
    joints `bus_idx` set from their counts, clipped to [lo, hi] (rad). Returns the number of
    joint values clipped."""
    n = 0
    for i in range(target.size):
        target[i] = base_rad[i]
    for j in range(bus_idx.size):
        target[bus_idx[j]] = q_counts[j] / counts_per_rad
    for i in range(target.size):
        v = target[i]
        if v < lo[i]:
            target[i] = lo[i]
            n += 1
        elif v > hi[i]:
            target[i] = hi[i]
            n += 1
    return n


@njit(cache=True)
def set_targets(q_rad, pos, targets_all):  # pragma: no cover - compiled
    """World.set_joint_targets: targets_all[pos] = q_rad; 1 if anything changed, 0 if not,
    -1 (nothing written) if a value is not finite."""
    for j in range(pos.size):
        if not np.isfinite(q_rad[j]):
            return -1
    changed = 0
    for j in range(pos.size):
        if targets_all[pos[j]] != q_rad[j]:
            targets_all[pos[j]] = q_rad[j]
            changed = 1
    return changed


# ---- World state after a step ---------------------------------------------------------------
# State vector (float64), filled from PyBullet's joint and link states (n movable joints):
#   q (n), qd (n), then the chest: CoM position (3), frame position (3), frame quaternion
#   xyzw (4), CoM linear velocity (3), angular velocity (3); each foot link: frame position
#   (3), quaternion (4); the platform: roll, pitch, roll rate, pitch rate; the base link's
#   inertial frame: position (3), quaternion (4) (double precision: PyBullet's link frames are
#   single precision, its CoM positions and base pose double).
def state_size(n: int) -> int:
    """Length of the World state vector for n movable joints."""
    return 2 * n + 16 + 2 * 7 + 4 + 7


# Contact rows (float64, one per contact point of the robot with the platform, from PyBullet's
# getContactPoints): link index A, position on A (3, world), contact distance, normal force,
# normal on B (3), lateral friction 1, its direction (3), lateral friction 2, its direction (3).
CONTACT_WIDTH = 17

# Derived vector (float64): chest R (9, row-major), IMU angular velocity (3, IMU frame), IMU
# point velocity (3, world), specific force (3, IMU frame), per foot: frame origin (3) and R (9),
# A0 (9), foot frame origins in the platform frame (2 x 3), CoM (3, world), base link inertial
# frame R (9), true FSR forces (8, N), per foot: loaded (sum of sole-normal forces > 0),
# near (a sole point within the contact tolerance), then "a non-foot link touches".
D_R, D_W, D_V, D_A = 0, 9, 12, 15
D_FEET = 18  # + 12 per foot: origin (3), R (9)
D_A0 = D_FEET + 24
D_FOOT_RAMP = D_A0 + 9
D_COM = D_FOOT_RAMP + 6  # right after the foot positions: one slice for the trace
D_BASE_R = D_COM + 3
D_FSR = D_BASE_R + 9
D_LOADED = D_FSR + 8
D_NEAR = D_LOADED + 2
D_OTHER = D_NEAR + 2
N_DERIVED = D_OTHER + 1
# per contact point (float64 rows, aligned with the contact rows): foot (0 R, 1 L, -1 other),
# position in the foot frame (3), force along the sole normal (N)
POINT_WIDTH = 5
# World parameter vector (float64): IMU point in the chest frame (3), foot offsets (2 x 3)
# and rotations (2 x 9) in their link frames, base inertial offset (3) and R (9, row-major),
# FSR geometry: rear (foot z), front - rear, per foot outer / inner lateral y (2 x 2), link
# indices of the R and L feet, contact tolerance (m), dt (s), g (m/s^2), the offset of data.com_g
W_IMU, W_FOOT_P, W_FOOT_R, W_BASE_P, W_BASE_R = 0, 3, 9, 27, 30
W_FSR = 39  # rear, span_u, R outer, R inner, L outer, L inner
W_FEET_LINK, W_TOL, W_DT, W_G, W_COMG = 45, 47, 48, 49, 50
N_WORLD_PARAMS = 51


@njit(cache=True)
def _quat_matrix(s, o, R, r0):  # pragma: no cover - compiled
    """Row-major rotation matrix of quaternion s[o:o+4] (x, y, z, w) into R[r0:r0+9]."""
    x, y, z, w = s[o], s[o + 1], s[o + 2], s[o + 3]
    dd = x * x + y * y + z * z + w * w
    k = 2.0 / dd
    xs, ys, zs = x * k, y * k, z * k
    wx, wy, wz = w * xs, w * ys, w * zs
    xx, xy, xz = x * xs, x * ys, x * zs
    yy, yz, zz = y * ys, y * zs, z * zs
    R[r0 + 0], R[r0 + 1], R[r0 + 2] = 1.0 - (yy + zz), xy - wz, xz + wy
    R[r0 + 3], R[r0 + 4], R[r0 + 5] = xy + wz, 1.0 - (xx + zz), yz - wx
    R[r0 + 6], R[r0 + 7], R[r0 + 8] = xz - wy, yz + wx, 1.0 - (xx + yy)


@njit(cache=True)
def derive_state(
    s, n, wp, contacts, v_prev, has_prev, q_model, q_pos, mf, buf, R_base, points, d
):  # pragma: no cover - compiled
    """Everything the cycle needs of the state after a step, from the state vector `s` (see
    state_size) and the contact rows, into `d` (N_DERIVED) and `points` (one row per contact):
    the IMU's true angular velocity and specific force, the foot frames, the platform
    orientation, the base pose, the whole-body CoM (the SESC of the true model: sesc's own
    kernel on q_model = s[q_pos], placed by the base pose) and the contacts per foot with the
    true FSR forces.

    wp: world parameters (N_WORLD_PARAMS). v_prev (3,): IMU point velocity after the step
    before (world, m/s; read unless has_prev is False: then the acceleration is 0). The
    specific force is the velocity difference over dt plus g along world z, in the IMU frame.
    mf, buf: the SESC model's packed arrays and a Data buffer; R_base (3, 3) scratch.
    """
    c = 2 * n
    _quat_matrix(s, c + 6, d, D_R)
    R = d[D_R : D_R + 9]
    ix, iy, iz = wp[W_IMU], wp[W_IMU + 1], wp[W_IMU + 2]
    rx = s[c + 3] + R[0] * ix + R[1] * iy + R[2] * iz - s[c]
    ry = s[c + 4] + R[3] * ix + R[4] * iy + R[5] * iz - s[c + 1]
    rz = s[c + 5] + R[6] * ix + R[7] * iy + R[8] * iz - s[c + 2]
    vx, vy, vz = s[c + 10], s[c + 11], s[c + 12]
    wx, wy, wz = s[c + 13], s[c + 14], s[c + 15]
    d[D_V] = vx + wy * rz - wz * ry
    d[D_V + 1] = vy + wz * rx - wx * rz
    d[D_V + 2] = vz + wx * ry - wy * rx
    for i in range(3):  # R^T w
        d[D_W + i] = R[i] * wx + R[3 + i] * wy + R[6 + i] * wz
    g = wp[W_G]
    if has_prev:
        k = 1.0 / wp[W_DT]
        ax = (d[D_V] - v_prev[0]) * k
        ay = (d[D_V + 1] - v_prev[1]) * k
        az = (d[D_V + 2] - v_prev[2]) * k + g
    else:
        ax, ay, az = 0.0, 0.0, g
    for i in range(3):
        d[D_A + i] = R[i] * ax + R[3 + i] * ay + R[6 + i] * az
    L = np.empty(9)
    for f in range(2):
        o = c + 16 + 7 * f
        _quat_matrix(s, o + 3, L, 0)
        b = D_FEET + 12 * f
        po = W_FOOT_P + 3 * f
        ro = W_FOOT_R + 9 * f
        for i in range(3):
            d[b + i] = (
                s[o + i] + L[3 * i] * wp[po] + L[3 * i + 1] * wp[po + 1] + L[3 * i + 2] * wp[po + 2]
            )
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for m in range(3):
                    acc += L[3 * i + m] * wp[ro + 3 * m + j]
                d[b + 3 + 3 * i + j] = acc
    r, p = s[c + 30], s[c + 31]
    cr, sr, cp, sp = np.cos(r), np.sin(r), np.cos(p), np.sin(p)
    A = d[D_A0 : D_A0 + 9]
    A[0], A[1], A[2] = cp, 0.0, sp
    A[3], A[4], A[5] = sr * sp, cr, -sr * cp
    A[6], A[7], A[8] = -cr * sp, sr, cr * cp
    for f in range(2):  # foot origin in the platform frame: p^T A0
        b = D_FEET + 12 * f
        for j in range(3):
            d[D_FOOT_RAMP + 3 * f + j] = d[b] * A[j] + d[b + 1] * A[3 + j] + d[b + 2] * A[6 + j]
    # base link: URDF frame = inertial frame minus its offset; the CoM by the SESC
    _quat_matrix(s, c + 37, d, D_BASE_R)
    Bi = d[D_BASE_R : D_BASE_R + 9]
    for i in range(3):
        for j in range(3):
            acc = 0.0
            for m in range(3):  # R = R_inertial @ R_offset^T
                acc += Bi[3 * i + m] * wp[W_BASE_R + 3 * j + m]
            R_base[i, j] = acc
    for j in range(q_pos.size):
        q_model[j] = s[q_pos[j]]
    _sesc_update(q_model, R_base, mf, buf, LEVEL_COM | LEVEL_BASE)
    cg = int(wp[W_COMG])
    for i in range(3):
        bp = s[c + 34 + i]
        for m in range(3):
            bp -= R_base[i, m] * wp[W_BASE_P + m]
        d[D_COM + i] = bp + buf[cg + i]
    # contacts: per foot, the point in the foot frame and the force along the sole normal
    # (foot x axis), friction included (PyBullet keeps a persistent contact's normal from
    # when it formed, so the normal force alone is along a stale direction on a tilted ramp)
    fr, fl, tol = wp[W_FEET_LINK], wp[W_FEET_LINK + 1], wp[W_TOL]
    d[D_LOADED] = d[D_LOADED + 1] = 0.0
    d[D_NEAR] = d[D_NEAR + 1] = 0.0
    d[D_OTHER] = 0.0
    sums = np.zeros(2)
    for k in range(contacts.shape[0]):
        cp_ = contacts[k]
        la = cp_[0]
        f = 0 if la == fr else (1 if la == fl else -1)
        points[k, 0] = f
        if f < 0:
            d[D_OTHER] = 1.0
            continue
        if cp_[4] <= tol:
            d[D_NEAR + f] = 1.0
        b = D_FEET + 12 * f
        dx, dy, dz = cp_[1] - d[b], cp_[2] - d[b + 1], cp_[3] - d[b + 2]
        Rf = d[b + 3 : b + 12]
        points[k, 1] = dx * Rf[0] + dy * Rf[3] + dz * Rf[6]
        points[k, 2] = dx * Rf[1] + dy * Rf[4] + dz * Rf[7]
        points[k, 3] = dx * Rf[2] + dy * Rf[5] + dz * Rf[8]
        force = (
            cp_[5] * (cp_[6] * Rf[0] + cp_[7] * Rf[3] + cp_[8] * Rf[6])
            + cp_[9] * (cp_[10] * Rf[0] + cp_[11] * Rf[3] + cp_[12] * Rf[6])
            + cp_[13] * (cp_[14] * Rf[0] + cp_[15] * Rf[3] + cp_[16] * Rf[6])
        )
        points[k, 4] = force
        sums[f] += force
    for f in range(2):
        d[D_LOADED + f] = 1.0 if sums[f] > 0.0 else 0.0
    # true FSR forces: the feet's points in contact order, split per foot
    rear, span_u = wp[W_FSR], wp[W_FSR + 1]
    for f in range(2):
        _fsr_foot(
            points,
            contacts.shape[0],
            f,
            rear,
            span_u,
            wp[W_FSR + 2 + 2 * f],
            wp[W_FSR + 3 + 2 * f],
            d,
            D_FSR + 4 * f,
        )


@njit(cache=True)
def _fsr_foot(points, n, foot, rear, span_u, out_y, in_y, out, o):  # pragma: no cover
    fo = fi = ro = ri = 0.0
    span_v = out_y - in_y
    for i in range(n):
        if points[i, 0] != foot:
            continue
        y, z, f = points[i, 2], points[i, 3], points[i, 4]
        u = min(1.0, max(0.0, (z - rear) / span_u))
        v = min(1.0, max(0.0, (y - in_y) / span_v))
        fo += f * u * v
        fi += f * u * (1.0 - v)
        ro += f * (1.0 - u) * v
        ri += f * (1.0 - u) * (1.0 - v)
    out[o], out[o + 1], out[o + 2], out[o + 3] = fo, fi, ro, ri


@njit(cache=True)
def pd_torques(q, qd, targets, pd_pos, kp, kd, force, tau):  # pragma: no cover - compiled
    """tau = kp (q_t - q) - kd qd, saturated at +-force, for the explicit-PD joints pd_pos."""
    for j in range(pd_pos.size):
        i = pd_pos[j]
        x = kp[j] * (targets[i] - q[i]) - kd[j] * qd[i]
        f = force[j]
        tau[j] = f if x > f else (-f if x < -f else x)
