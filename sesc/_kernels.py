"""numba kernels of the hot path (scalar loops, no allocation).

Packed arrays (layout constants in sesc.model):
  mf (nb, 26) float64: X rotation (9, row-major), X translation (3), axis in the body frame (3),
     axis in the parent body frame X.R a (3), r at q = 0 (3), mass fraction M_sub / M (1),
     parent body, q index, joint type (0 root, 1 revolute, 2 prismatic), number of frames,
     stored as floats
  ff (nf, 13) float64: frame rotation in its body (9), position (3), body index (1)
  buf: flat Data buffer, offsets computed from nb and nf exactly as sesc.model._layout does.
Few, packed arguments keep numba's per-call dispatch cost low (about 0.15 us per array).
"""

from __future__ import annotations

import numpy as np
from numba import njit

LEVEL_COM, LEVEL_JAC, LEVEL_BASE, LEVEL_NO_POS = 1, 2, 4, 8
ERRORS = {
    1: "q: contains a non-finite value (NaN or inf)",
    2: "base_rotation: not a rotation matrix (expected orthonormal 3x3 with det +1)",
    3: "q: wrong length for this model",
    4: "data: buffer does not belong to this model (use model.create_data())",
    5: "base_rotation: expected shape (3, 3) (or (N, 3, 3) for a batch)",
    6: "frame: index out of range",
    7: "internal: output buffer shape mismatch",
}


# ---- sin/cos ------------------------------------------------------------------------------
# fdlibm / FreeBSD k_sin.c, k_cos.c kernels on [-pi/4, pi/4] with a Cody-Waite reduction by
# pi/2: branch-free, so LLVM vectorises the loops over the batch. Accurate to about 1 ulp for
# |q| < 1e5 rad; larger angles go through libm.
_S1, _S2, _S3 = -1.66666666666666324348e-01, 8.33333333332248946124e-03, -1.98412698298579493134e-04
_S4, _S5, _S6 = 2.75573137070700676789e-06, -2.50507602534068634195e-08, 1.58969099521155010221e-10
_C1, _C2, _C3 = 4.16666666666666019037e-02, -1.38888888888741095749e-03, 2.48015872894767294178e-05
_C4, _C5, _C6 = -2.75573143513906633035e-07, 2.08757232129817482790e-09, -1.13596475577881948265e-11
_INVPIO2 = 6.36619772367581382433e-01
_PIO2_1, _PIO2_2, _PIO2_2T = (
    1.57079632673412561417e00,
    6.07710050630396597660e-11,
    2.02226624879595063154e-21,
)
_CHUNK = 64


@njit(inline="always")
def _sincos(x):  # pragma: no cover - compiled
    fn = np.floor(x * _INVPIO2 + 0.5)
    y = ((x - fn * _PIO2_1) - fn * _PIO2_2) - fn * _PIO2_2T
    z = y * y
    w = z * z
    r = _S2 + z * (_S3 + z * _S4) + z * w * (_S5 + z * _S6)
    sn = y + z * y * (_S1 + z * r)
    r = z * (_C1 + z * (_C2 + z * _C3)) + w * w * (_C4 + z * (_C5 + z * _C6))
    hz = 0.5 * z
    w = 1.0 - hz
    cs = w + (((1.0 - w) - hz) + z * r)
    quadrant = np.int64(fn) & 3
    s1 = cs if quadrant & 1 else sn
    c1 = -sn if quadrant & 1 else cs
    s2 = -s1 if quadrant & 2 else s1
    c2 = -c1 if quadrant & 2 else c1
    return s2, c2


@njit(
    "int64(float64[::1], float64[:, ::1], float64[:, ::1], float64[::1], int64)",
    cache=True,
    boundscheck=False,
    fastmath={"contract"},
)
def update(q, a0, mf, buf, level):  # pragma: no cover - compiled
    """Forward kinematics (+ CoM if level & 1, + CoM Jacobian if level & 2, + their rotation by
    a0 into the gravity frame if level & 4; level & 8 skips the body positions data.p, which
    the CoM and its Jacobian do not need). Writes into buf."""
    nb = mf.shape[0]
    nq = nb - 1
    o_p = 9 * nb
    o_r = 12 * nb
    o_s = 15 * nb
    o_com = 18 * nb
    o_comg = o_com + 3
    o_j = o_com + 6
    o_jg = o_j + 3 * nq
    if q.shape[0] != nq:
        return 3
    if buf.shape[0] != o_jg + 9 * nq + 12 * int(mf[0, 25]):
        return 4
    if a0.shape[0] != 3 or a0.shape[1] != 3:
        return 5
    for i in range(nq):
        if not np.isfinite(q[i]):
            return 1
    if level & 4:
        for i in range(3):
            for j in range(3):
                d = a0[i, 0] * a0[j, 0] + a0[i, 1] * a0[j, 1] + a0[i, 2] * a0[j, 2]
                if abs(d - (1.0 if i == j else 0.0)) > 1e-6:
                    return 2
        det = (
            a0[0, 0] * (a0[1, 1] * a0[2, 2] - a0[1, 2] * a0[2, 1])
            - a0[0, 1] * (a0[1, 0] * a0[2, 2] - a0[1, 2] * a0[2, 0])
            + a0[0, 2] * (a0[1, 0] * a0[2, 1] - a0[1, 1] * a0[2, 0])
        )
        if det < 0.0:
            return 2
    for i in range(9):
        buf[i] = 0.0
    buf[0] = 1.0
    buf[4] = 1.0
    buf[8] = 1.0
    buf[o_p] = 0.0
    buf[o_p + 1] = 0.0
    buf[o_p + 2] = 0.0
    for k in range(nb):
        for i in range(3):
            buf[o_r + 3 * k + i] = mf[k, 18 + i]
    skip_pos = level & 8 != 0  # the CoM and its Jacobian need no body positions
    for k in range(1, nb):
        par = int(mf[k, 22])
        qk = q[int(mf[k, 23])]
        rp = 9 * par
        rk = 9 * k
        # RX = R_parent @ X.R
        rx00 = buf[rp] * mf[k, 0] + buf[rp + 1] * mf[k, 3] + buf[rp + 2] * mf[k, 6]
        rx01 = buf[rp] * mf[k, 1] + buf[rp + 1] * mf[k, 4] + buf[rp + 2] * mf[k, 7]
        rx02 = buf[rp] * mf[k, 2] + buf[rp + 1] * mf[k, 5] + buf[rp + 2] * mf[k, 8]
        rx10 = buf[rp + 3] * mf[k, 0] + buf[rp + 4] * mf[k, 3] + buf[rp + 5] * mf[k, 6]
        rx11 = buf[rp + 3] * mf[k, 1] + buf[rp + 4] * mf[k, 4] + buf[rp + 5] * mf[k, 7]
        rx12 = buf[rp + 3] * mf[k, 2] + buf[rp + 4] * mf[k, 5] + buf[rp + 5] * mf[k, 8]
        rx20 = buf[rp + 6] * mf[k, 0] + buf[rp + 7] * mf[k, 3] + buf[rp + 8] * mf[k, 6]
        rx21 = buf[rp + 6] * mf[k, 1] + buf[rp + 7] * mf[k, 4] + buf[rp + 8] * mf[k, 7]
        rx22 = buf[rp + 6] * mf[k, 2] + buf[rp + 7] * mf[k, 5] + buf[rp + 8] * mf[k, 8]
        px = mf[k, 9]
        py = mf[k, 10]
        pz = mf[k, 11]
        if int(mf[k, 24]) == 2:
            px += mf[k, 15] * qk
            py += mf[k, 16] * qk
            pz += mf[k, 17] * qk
            mu = mf[k, 21] * qk
            buf[o_r + 3 * par] += mu * mf[k, 15]
            buf[o_r + 3 * par + 1] += mu * mf[k, 16]
            buf[o_r + 3 * par + 2] += mu * mf[k, 17]
            buf[rk] = rx00
            buf[rk + 1] = rx01
            buf[rk + 2] = rx02
            buf[rk + 3] = rx10
            buf[rk + 4] = rx11
            buf[rk + 5] = rx12
            buf[rk + 6] = rx20
            buf[rk + 7] = rx21
            buf[rk + 8] = rx22
        else:
            ax = mf[k, 12]
            ay = mf[k, 13]
            az = mf[k, 14]
            if abs(qk) < 1e5:
                s, c = _sincos(qk)
            else:
                s, c = np.sin(qk), np.cos(qk)
            v = 1.0 - c
            m00 = c + v * ax * ax
            m01 = v * ax * ay - s * az
            m02 = v * ax * az + s * ay
            m10 = v * ax * ay + s * az
            m11 = c + v * ay * ay
            m12 = v * ay * az - s * ax
            m20 = v * ax * az - s * ay
            m21 = v * ay * az + s * ax
            m22 = c + v * az * az
            buf[rk] = rx00 * m00 + rx01 * m10 + rx02 * m20
            buf[rk + 1] = rx00 * m01 + rx01 * m11 + rx02 * m21
            buf[rk + 2] = rx00 * m02 + rx01 * m12 + rx02 * m22
            buf[rk + 3] = rx10 * m00 + rx11 * m10 + rx12 * m20
            buf[rk + 4] = rx10 * m01 + rx11 * m11 + rx12 * m21
            buf[rk + 5] = rx10 * m02 + rx11 * m12 + rx12 * m22
            buf[rk + 6] = rx20 * m00 + rx21 * m10 + rx22 * m20
            buf[rk + 7] = rx20 * m01 + rx21 * m11 + rx22 * m21
            buf[rk + 8] = rx20 * m02 + rx21 * m12 + rx22 * m22
        if skip_pos:
            continue
        pp = o_p + 3 * par
        buf[o_p + 3 * k] = buf[pp] + buf[rp] * px + buf[rp + 1] * py + buf[rp + 2] * pz
        buf[o_p + 3 * k + 1] = buf[pp + 1] + buf[rp + 3] * px + buf[rp + 4] * py + buf[rp + 5] * pz
        buf[o_p + 3 * k + 2] = buf[pp + 2] + buf[rp + 6] * px + buf[rp + 7] * py + buf[rp + 8] * pz
    if level & 3 == 0:
        return 0
    # s_k = R_k r_k, then subtree sums (children have larger indices than parents)
    for k in range(nb):
        rk = 9 * k
        x = buf[o_r + 3 * k]
        y = buf[o_r + 3 * k + 1]
        z = buf[o_r + 3 * k + 2]
        buf[o_s + 3 * k] = buf[rk] * x + buf[rk + 1] * y + buf[rk + 2] * z
        buf[o_s + 3 * k + 1] = buf[rk + 3] * x + buf[rk + 4] * y + buf[rk + 5] * z
        buf[o_s + 3 * k + 2] = buf[rk + 6] * x + buf[rk + 7] * y + buf[rk + 8] * z
    for k in range(nb - 1, 0, -1):
        par = int(mf[k, 22])
        for i in range(3):
            buf[o_s + 3 * par + i] += buf[o_s + 3 * k + i]
    for i in range(3):
        buf[o_com + i] = buf[o_s + i]
    if level & 2:
        for k in range(1, nb):
            col = int(mf[k, 23])
            if int(mf[k, 24]) == 2:
                rp = 9 * int(mf[k, 22])
                mu = mf[k, 21]
                for i in range(3):
                    buf[o_j + i * nq + col] = mu * (
                        buf[rp + 3 * i] * mf[k, 15]
                        + buf[rp + 3 * i + 1] * mf[k, 16]
                        + buf[rp + 3 * i + 2] * mf[k, 17]
                    )
            else:
                rk = 9 * k
                wx = buf[rk] * mf[k, 12] + buf[rk + 1] * mf[k, 13] + buf[rk + 2] * mf[k, 14]
                wy = buf[rk + 3] * mf[k, 12] + buf[rk + 4] * mf[k, 13] + buf[rk + 5] * mf[k, 14]
                wz = buf[rk + 6] * mf[k, 12] + buf[rk + 7] * mf[k, 13] + buf[rk + 8] * mf[k, 14]
                sx = buf[o_s + 3 * k]
                sy = buf[o_s + 3 * k + 1]
                sz = buf[o_s + 3 * k + 2]
                buf[o_j + col] = wy * sz - wz * sy
                buf[o_j + nq + col] = wz * sx - wx * sz
                buf[o_j + 2 * nq + col] = wx * sy - wy * sx
    if level & 4:
        for i in range(3):
            buf[o_comg + i] = (
                a0[i, 0] * buf[o_com] + a0[i, 1] * buf[o_com + 1] + a0[i, 2] * buf[o_com + 2]
            )
        if level & 2:
            for i in range(3):
                for c in range(nq):
                    buf[o_jg + i * nq + c] = (
                        a0[i, 0] * buf[o_j + c]
                        + a0[i, 1] * buf[o_j + nq + c]
                        + a0[i, 2] * buf[o_j + 2 * nq + c]
                    )
    return 0


#: Header of a bound workspace (see update_out): [nb, identity (9), mf (26 nb), Data buffer].
WS_HEAD = 10


@njit(
    "int64(float64[::1], float64[::1], float64[::1], int64)",
    cache=True,
    boundscheck=False,
    fastmath={"contract"},
)
def update_out(q, ws, out, level):  # pragma: no cover - compiled
    """`update` on a workspace that carries its model (Sesc's per-thread internal one), then
    the CoM into out[:3] and, if level & 2, the Jacobian (3, nq, row-major) into out[3:]: the
    convenience methods' single call (few array arguments: each costs numba's dispatch about
    0.1 us). ws = [nb, identity 3x3 (9), mf (nb x 26), Data buffer]."""
    nb = int(ws[0])
    nq = nb - 1
    o_buf = WS_HEAD + 26 * nb
    if out.shape[0] != (3 + 3 * nq if level & 2 else 3):
        return 7
    buf = ws[o_buf:]
    code = update(q, ws[1:10].reshape((3, 3)), ws[10:o_buf].reshape((nb, 26)), buf, level)
    if code:
        return code
    o_com = 18 * nb
    for i in range(3):
        out[i] = buf[o_com + i]
    if level & 2:
        o_j = o_com + 6
        for e in range(3 * nq):
            out[3 + e] = buf[o_j + e]
    return 0


@njit(
    "int64(float64[:, ::1], float64[:, ::1], float64[::1], int64, boolean)",
    cache=True,
    boundscheck=False,
)
def frame(mf, ff, buf, fid, want_jac):  # pragma: no cover - compiled
    """Placement of frame fid into its slot (after update); its (6, nq) Jacobian if want_jac."""
    nb = mf.shape[0]
    nq = nb - 1
    nf = ff.shape[0]
    o_p = 9 * nb
    o_fr = 18 * nb + 6 + 6 * nq
    o_fp = o_fr + 9 * nf
    o_fj = o_fp + 3 * nf
    if buf.shape[0] != o_fj + 6 * nq:
        return 4
    if fid < 0 or fid >= nf or ff.shape[1] != 13:
        return 6
    b = int(ff[fid, 12])
    rb = 9 * b
    fr = o_fr + 9 * fid
    for i in range(3):
        for j in range(3):
            buf[fr + 3 * i + j] = (
                buf[rb + 3 * i] * ff[fid, j]
                + buf[rb + 3 * i + 1] * ff[fid, 3 + j]
                + buf[rb + 3 * i + 2] * ff[fid, 6 + j]
            )
    fp = o_fp + 3 * fid
    for i in range(3):
        buf[fp + i] = (
            buf[o_p + 3 * b + i]
            + buf[rb + 3 * i] * ff[fid, 9]
            + buf[rb + 3 * i + 1] * ff[fid, 10]
            + buf[rb + 3 * i + 2] * ff[fid, 11]
        )
    if not want_jac:
        return 0
    for i in range(6 * nq):
        buf[o_fj + i] = 0.0
    x = buf[fp]
    y = buf[fp + 1]
    z = buf[fp + 2]
    k = b
    while k > 0:
        col = int(mf[k, 23])
        if int(mf[k, 24]) == 2:
            rp = 9 * int(mf[k, 22])
            for i in range(3):
                buf[o_fj + i * nq + col] = (
                    buf[rp + 3 * i] * mf[k, 15]
                    + buf[rp + 3 * i + 1] * mf[k, 16]
                    + buf[rp + 3 * i + 2] * mf[k, 17]
                )
        else:
            rk = 9 * k
            wx = buf[rk] * mf[k, 12] + buf[rk + 1] * mf[k, 13] + buf[rk + 2] * mf[k, 14]
            wy = buf[rk + 3] * mf[k, 12] + buf[rk + 4] * mf[k, 13] + buf[rk + 5] * mf[k, 14]
            wz = buf[rk + 6] * mf[k, 12] + buf[rk + 7] * mf[k, 13] + buf[rk + 8] * mf[k, 14]
            dx = x - buf[o_p + 3 * k]
            dy = y - buf[o_p + 3 * k + 1]
            dz = z - buf[o_p + 3 * k + 2]
            buf[o_fj + col] = wy * dz - wz * dy
            buf[o_fj + nq + col] = wz * dx - wx * dz
            buf[o_fj + 2 * nq + col] = wx * dy - wy * dx
            buf[o_fj + 3 * nq + col] = wx
            buf[o_fj + 4 * nq + col] = wy
            buf[o_fj + 5 * nq + col] = wz
        k = int(mf[k, 22])
    return 0


# Compiled lazily (first batch call), not at import: sesc.algorithms always passes float64
# C-contiguous arrays of fixed ranks, so only one signature is ever compiled.
@njit(cache=True, nogil=True, boundscheck=False, fastmath={"contract"})  # FMA only
def batch_simd(qs, a0s, mf, out_com, out_j, level):  # pragma: no cover - compiled
    """CoM (and Jacobian if level & 2, rotated by a0s if level & 4) of every row of qs (N, nq),
    chunk by chunk with the batch as the inner (vectorised) loop. a0s is (1 or N, 3, 3)."""
    nb = mf.shape[0]
    nq = nb - 1
    n_all = qs.shape[0]
    if qs.shape[1] != nq:
        return 3
    if a0s.shape[1] != 3 or a0s.shape[2] != 3 or (a0s.shape[0] != 1 and a0s.shape[0] != n_all):
        return 5
    if out_com.shape[0] != n_all or (level & 2 and out_j.shape[0] != n_all):
        return 7
    big = False  # any |q| beyond the polynomial sin/cos range: use libm for the whole batch
    for n in range(n_all):
        for i in range(nq):
            x = abs(qs[n, i])
            if not x <= 1e5:
                if not np.isfinite(x):
                    return 1
                big = True
    if level & 4:
        for n in range(a0s.shape[0]):
            for i in range(3):
                for j in range(3):
                    d = a0s[n, i, 0] * a0s[n, j, 0] + a0s[n, i, 1] * a0s[n, j, 1]
                    d += a0s[n, i, 2] * a0s[n, j, 2]
                    if abs(d - (1.0 if i == j else 0.0)) > 1e-6:
                        return 2
            a = a0s[n]
            det = (
                a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
                - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
                + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0])
            )
            if det < 0.0:
                return 2
    C = _CHUNK
    CS = C + 8  # row stride: not a power of two, so the rows do not share L1 sets
    # st[k] holds, for a chunk of CS configurations (the inner, vectorised index): rows 0-8 R_k
    # (row-major), 9-11 the joint axis in the root frame (times mu if prismatic), 12-14
    # w_k = R_k r_k (then its subtree sum), 15-17 q, sin q, cos q. Each main loop reads and
    # writes one row view only, so LLVM needs no runtime alias checks to vectorise it.
    st = np.empty((nb, 18 * CS))
    jb = np.empty(3 * nq * CS)
    for start in range(0, n_all, C):
        m = min(C, n_all - start)
        root = st[0]
        for i in range(9):
            v = 1.0 if i % 4 == 0 else 0.0
            for n in range(m):
                root[i * CS + n] = v
        for i in range(3):
            v = mf[0, 18 + i]
            for n in range(m):
                root[(12 + i) * CS + n] = v
        for k in range(1, nb):
            par = int(mf[k, 22])
            col = int(mf[k, 23])
            x00, x01, x02 = mf[k, 0], mf[k, 1], mf[k, 2]
            x10, x11, x12 = mf[k, 3], mf[k, 4], mf[k, 5]
            x20, x21, x22 = mf[k, 6], mf[k, 7], mf[k, 8]
            ux, uy, uz = mf[k, 12], mf[k, 13], mf[k, 14]
            r0x, r0y, r0z = mf[k, 18], mf[k, 19], mf[k, 20]
            mu = mf[k, 21]
            src = st[par]
            d = st[k]
            # X.R exactly the identity (a unit diagonal is not enough in floating point: a 1e-9
            # rad rpy has cos == 1.0 and sin == 1e-9)
            xid = x00 == 1.0 and x11 == 1.0 and x22 == 1.0
            xid = xid and x01 == 0.0 and x02 == 0.0 and x10 == 0.0
            xid = xid and x12 == 0.0 and x20 == 0.0 and x21 == 0.0
            for n in range(m):
                d[15 * CS + n] = qs[start + n, col]
            if int(mf[k, 24]) == 2:
                for i in range(9 * CS):
                    d[i] = src[i]
                px, py, pz = mf[k, 15], mf[k, 16], mf[k, 17]
                for n in range(m):
                    p00, p01, p02 = d[n], d[CS + n], d[2 * CS + n]
                    p10, p11, p12 = d[3 * CS + n], d[4 * CS + n], d[5 * CS + n]
                    p20, p21, p22 = d[6 * CS + n], d[7 * CS + n], d[8 * CS + n]
                    a00 = p00 * x00 + p01 * x10 + p02 * x20
                    a01 = p00 * x01 + p01 * x11 + p02 * x21
                    a02 = p00 * x02 + p01 * x12 + p02 * x22
                    a10 = p10 * x00 + p11 * x10 + p12 * x20
                    a11 = p10 * x01 + p11 * x11 + p12 * x21
                    a12 = p10 * x02 + p11 * x12 + p12 * x22
                    a20 = p20 * x00 + p21 * x10 + p22 * x20
                    a21 = p20 * x01 + p21 * x11 + p22 * x21
                    a22 = p20 * x02 + p21 * x12 + p22 * x22
                    # world direction of the slide times mu: the Jacobian column
                    d[9 * CS + n] = mu * (p00 * px + p01 * py + p02 * pz)
                    d[10 * CS + n] = mu * (p10 * px + p11 * py + p12 * pz)
                    d[11 * CS + n] = mu * (p20 * px + p21 * py + p22 * pz)
                    d[n] = a00
                    d[CS + n] = a01
                    d[2 * CS + n] = a02
                    d[3 * CS + n] = a10
                    d[4 * CS + n] = a11
                    d[5 * CS + n] = a12
                    d[6 * CS + n] = a20
                    d[7 * CS + n] = a21
                    d[8 * CS + n] = a22
                    d[12 * CS + n] = a00 * r0x + a01 * r0y + a02 * r0z
                    d[13 * CS + n] = a10 * r0x + a11 * r0y + a12 * r0z
                    d[14 * CS + n] = a20 * r0x + a21 * r0y + a22 * r0z
                # the parent's r gains mu X.R a q (the q-dependent d term)
                for i in range(3):
                    for n in range(m):
                        src[(12 + i) * CS + n] += d[15 * CS + n] * d[(9 + i) * CS + n]
            else:
                # A = R_parent @ X.R, read from the parent's rows when X.R = I (the usual joint
                # origin, rpy = 0), else computed into d first
                if xid:
                    for i in range(9 * CS):
                        d[i] = src[i]
                else:
                    for n in range(m):
                        p00, p01, p02 = src[n], src[CS + n], src[2 * CS + n]
                        p10, p11, p12 = src[3 * CS + n], src[4 * CS + n], src[5 * CS + n]
                        p20, p21, p22 = src[6 * CS + n], src[7 * CS + n], src[8 * CS + n]
                        d[n] = p00 * x00 + p01 * x10 + p02 * x20
                        d[CS + n] = p00 * x01 + p01 * x11 + p02 * x21
                        d[2 * CS + n] = p00 * x02 + p01 * x12 + p02 * x22
                        d[3 * CS + n] = p10 * x00 + p11 * x10 + p12 * x20
                        d[4 * CS + n] = p10 * x01 + p11 * x11 + p12 * x21
                        d[5 * CS + n] = p10 * x02 + p11 * x12 + p12 * x22
                        d[6 * CS + n] = p20 * x00 + p21 * x10 + p22 * x20
                        d[7 * CS + n] = p20 * x01 + p21 * x11 + p22 * x21
                        d[8 * CS + n] = p20 * x02 + p21 * x12 + p22 * x22
                ra = d
                if big:
                    for n in range(m):
                        d[16 * CS + n] = np.sin(d[15 * CS + n])
                        d[17 * CS + n] = np.cos(d[15 * CS + n])
                else:
                    for n in range(m):
                        s_, c_ = _sincos(d[15 * CS + n])
                        d[16 * CS + n] = s_
                        d[17 * CS + n] = c_
                # axis-aligned joints (the common case) skip the general Rodrigues product
                sg = ux + uy + uz
                aligned = abs(sg) == 1.0 and (ux == 0.0) + (uy == 0.0) + (uz == 0.0) == 2
                if aligned and uz != 0.0:
                    for n in range(m):
                        s = sg * d[16 * CS + n]
                        c = d[17 * CS + n]
                        a00, a01, a02 = ra[n], ra[CS + n], ra[2 * CS + n]
                        a10, a11, a12 = ra[3 * CS + n], ra[4 * CS + n], ra[5 * CS + n]
                        a20, a21, a22 = ra[6 * CS + n], ra[7 * CS + n], ra[8 * CS + n]
                        b02 = a02
                        b00 = a00 * c + a01 * s
                        b01 = a01 * c - a00 * s
                        b12 = a12
                        b10 = a10 * c + a11 * s
                        b11 = a11 * c - a10 * s
                        b22 = a22
                        b20 = a20 * c + a21 * s
                        b21 = a21 * c - a20 * s
                        d[0 * CS + n] = b00
                        d[1 * CS + n] = b01
                        d[2 * CS + n] = b02
                        d[3 * CS + n] = b10
                        d[4 * CS + n] = b11
                        d[5 * CS + n] = b12
                        d[6 * CS + n] = b20
                        d[7 * CS + n] = b21
                        d[8 * CS + n] = b22
                        d[9 * CS + n] = sg * a02
                        d[10 * CS + n] = sg * a12
                        d[11 * CS + n] = sg * a22
                        d[12 * CS + n] = b00 * r0x + b01 * r0y + b02 * r0z
                        d[13 * CS + n] = b10 * r0x + b11 * r0y + b12 * r0z
                        d[14 * CS + n] = b20 * r0x + b21 * r0y + b22 * r0z
                elif aligned and ux != 0.0:
                    for n in range(m):
                        s = sg * d[16 * CS + n]
                        c = d[17 * CS + n]
                        a00, a01, a02 = ra[n], ra[CS + n], ra[2 * CS + n]
                        a10, a11, a12 = ra[3 * CS + n], ra[4 * CS + n], ra[5 * CS + n]
                        a20, a21, a22 = ra[6 * CS + n], ra[7 * CS + n], ra[8 * CS + n]
                        b00 = a00
                        b01 = a01 * c + a02 * s
                        b02 = a02 * c - a01 * s
                        b10 = a10
                        b11 = a11 * c + a12 * s
                        b12 = a12 * c - a11 * s
                        b20 = a20
                        b21 = a21 * c + a22 * s
                        b22 = a22 * c - a21 * s
                        d[0 * CS + n] = b00
                        d[1 * CS + n] = b01
                        d[2 * CS + n] = b02
                        d[3 * CS + n] = b10
                        d[4 * CS + n] = b11
                        d[5 * CS + n] = b12
                        d[6 * CS + n] = b20
                        d[7 * CS + n] = b21
                        d[8 * CS + n] = b22
                        d[9 * CS + n] = sg * a00
                        d[10 * CS + n] = sg * a10
                        d[11 * CS + n] = sg * a20
                        d[12 * CS + n] = b00 * r0x + b01 * r0y + b02 * r0z
                        d[13 * CS + n] = b10 * r0x + b11 * r0y + b12 * r0z
                        d[14 * CS + n] = b20 * r0x + b21 * r0y + b22 * r0z
                elif aligned:
                    for n in range(m):
                        s = sg * d[16 * CS + n]
                        c = d[17 * CS + n]
                        a00, a01, a02 = ra[n], ra[CS + n], ra[2 * CS + n]
                        a10, a11, a12 = ra[3 * CS + n], ra[4 * CS + n], ra[5 * CS + n]
                        a20, a21, a22 = ra[6 * CS + n], ra[7 * CS + n], ra[8 * CS + n]
                        b01 = a01
                        b02 = a02 * c + a00 * s
                        b00 = a00 * c - a02 * s
                        b11 = a11
                        b12 = a12 * c + a10 * s
                        b10 = a10 * c - a12 * s
                        b21 = a21
                        b22 = a22 * c + a20 * s
                        b20 = a20 * c - a22 * s
                        d[0 * CS + n] = b00
                        d[1 * CS + n] = b01
                        d[2 * CS + n] = b02
                        d[3 * CS + n] = b10
                        d[4 * CS + n] = b11
                        d[5 * CS + n] = b12
                        d[6 * CS + n] = b20
                        d[7 * CS + n] = b21
                        d[8 * CS + n] = b22
                        d[9 * CS + n] = sg * a01
                        d[10 * CS + n] = sg * a11
                        d[11 * CS + n] = sg * a21
                        d[12 * CS + n] = b00 * r0x + b01 * r0y + b02 * r0z
                        d[13 * CS + n] = b10 * r0x + b11 * r0y + b12 * r0z
                        d[14 * CS + n] = b20 * r0x + b21 * r0y + b22 * r0z
                else:
                    for n in range(m):
                        s = d[16 * CS + n]
                        c = d[17 * CS + n]
                        v = 1.0 - c
                        m00 = c + v * ux * ux
                        m01 = v * ux * uy - s * uz
                        m02 = v * ux * uz + s * uy
                        m10 = v * ux * uy + s * uz
                        m11 = c + v * uy * uy
                        m12 = v * uy * uz - s * ux
                        m20 = v * ux * uz - s * uy
                        m21 = v * uy * uz + s * ux
                        m22 = c + v * uz * uz
                        a00, a01, a02 = ra[n], ra[CS + n], ra[2 * CS + n]
                        a10, a11, a12 = ra[3 * CS + n], ra[4 * CS + n], ra[5 * CS + n]
                        a20, a21, a22 = ra[6 * CS + n], ra[7 * CS + n], ra[8 * CS + n]
                        b00 = a00 * m00 + a01 * m10 + a02 * m20
                        b01 = a00 * m01 + a01 * m11 + a02 * m21
                        b02 = a00 * m02 + a01 * m12 + a02 * m22
                        b10 = a10 * m00 + a11 * m10 + a12 * m20
                        b11 = a10 * m01 + a11 * m11 + a12 * m21
                        b12 = a10 * m02 + a11 * m12 + a12 * m22
                        b20 = a20 * m00 + a21 * m10 + a22 * m20
                        b21 = a20 * m01 + a21 * m11 + a22 * m21
                        b22 = a20 * m02 + a21 * m12 + a22 * m22
                        d[n] = b00
                        d[CS + n] = b01
                        d[2 * CS + n] = b02
                        d[3 * CS + n] = b10
                        d[4 * CS + n] = b11
                        d[5 * CS + n] = b12
                        d[6 * CS + n] = b20
                        d[7 * CS + n] = b21
                        d[8 * CS + n] = b22
                        d[9 * CS + n] = a00 * ux + a01 * uy + a02 * uz
                        d[10 * CS + n] = a10 * ux + a11 * uy + a12 * uz
                        d[11 * CS + n] = a20 * ux + a21 * uy + a22 * uz
                        d[12 * CS + n] = b00 * r0x + b01 * r0y + b02 * r0z
                        d[13 * CS + n] = b10 * r0x + b11 * r0y + b12 * r0z
                        d[14 * CS + n] = b20 * r0x + b21 * r0y + b22 * r0z
        for k in range(nb - 1, 0, -1):
            src = st[int(mf[k, 22])]
            dst = st[k]
            for i in range(12 * CS, 15 * CS):
                src[i] += dst[i]
        shared = a0s.shape[0] == 1
        for n in range(m):
            cx, cy, cz = st[0, 12 * CS + n], st[0, 13 * CS + n], st[0, 14 * CS + n]
            if level & 4:
                a = a0s[0] if shared else a0s[start + n]
                out_com[start + n, 0] = a[0, 0] * cx + a[0, 1] * cy + a[0, 2] * cz
                out_com[start + n, 1] = a[1, 0] * cx + a[1, 1] * cy + a[1, 2] * cz
                out_com[start + n, 2] = a[2, 0] * cx + a[2, 1] * cy + a[2, 2] * cz
            else:
                out_com[start + n, 0] = cx
                out_com[start + n, 1] = cy
                out_com[start + n, 2] = cz
        if level & 2:
            if level & 4 == 0:  # straight into out_j, no transpose
                for k in range(1, nb):
                    col = int(mf[k, 23])
                    d = st[k]
                    if int(mf[k, 24]) == 2:
                        for i in range(3):
                            for n in range(m):
                                out_j[start + n, i, col] = d[(9 + i) * CS + n]
                    else:
                        for n in range(m):
                            ux_, uy_, uz_ = d[9 * CS + n], d[10 * CS + n], d[11 * CS + n]
                            sx, sy, sz = d[12 * CS + n], d[13 * CS + n], d[14 * CS + n]
                            out_j[start + n, 0, col] = uy_ * sz - uz_ * sy
                            out_j[start + n, 1, col] = uz_ * sx - ux_ * sz
                            out_j[start + n, 2, col] = ux_ * sy - uy_ * sx
            else:
                # columns into jb (3 nq rows of CS, vectorised), then out_j[n] rows contiguous
                for k in range(1, nb):
                    col = int(mf[k, 23])
                    d = st[k]
                    if int(mf[k, 24]) == 2:
                        for i in range(3):
                            for n in range(m):
                                jb[(i * nq + col) * CS + n] = d[(9 + i) * CS + n]
                    else:
                        for n in range(m):
                            ux_, uy_, uz_ = d[9 * CS + n], d[10 * CS + n], d[11 * CS + n]
                            sx, sy, sz = d[12 * CS + n], d[13 * CS + n], d[14 * CS + n]
                            jb[col * CS + n] = uy_ * sz - uz_ * sy
                            jb[(nq + col) * CS + n] = uz_ * sx - ux_ * sz
                            jb[(2 * nq + col) * CS + n] = ux_ * sy - uy_ * sx
                if level & 4:
                    for n in range(m):
                        o = out_j[start + n]
                        a = a0s[0] if shared else a0s[start + n]
                        for c in range(nq):
                            jx = jb[c * CS + n]
                            jy = jb[(nq + c) * CS + n]
                            jz = jb[(2 * nq + c) * CS + n]
                            o[0, c] = a[0, 0] * jx + a[0, 1] * jy + a[0, 2] * jz
                            o[1, c] = a[1, 0] * jx + a[1, 1] * jy + a[1, 2] * jz
                            o[2, c] = a[2, 0] * jx + a[2, 1] * jy + a[2, 2] * jz
                else:
                    flat = out_j.reshape(-1)
                    width = 3 * nq
                    for n in range(m):
                        base = (start + n) * width
                        for e in range(width):
                            flat[base + e] = jb[e * CS + n]
    return 0
