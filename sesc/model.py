"""The SESC model (immutable) and its Data workspace (preallocated buffers).

Bodies are the rigid groups of links joined by fixed joints. Body 0 is the root body; its frame
is the root link frame. Every other body k is moved by exactly one joint; its frame sits on that
joint, so its placement in the parent body frame is ``X_k @ M(a_k, q)`` with a constant X_k and
the joint motion M about/along the unit axis a_k. A joint traversed against its URDF direction
(after re-rooting) gets a_k = -axis, which keeps q's physical meaning and sign.

SESC vectors (paper eq. 5 generalised to trees), in each body frame:
    r_k = (m_k c_k + sum over child bodies j of M_sub(j) d_j) / M
with d_j the origin of body j in body k; for a prismatic joint d_j = X_j.p + X_j.R a_j q_j, so
r_k gains mu_j X_j.R a_j q_j with mu_j = M_sub(j) / M. Then CoM = sum_k R_k r_k (eq. 7).
"""

from __future__ import annotations

import sys
import threading

import numpy as np

from sesc._kernels import LEVEL_COM, LEVEL_JAC, LEVEL_NO_POS, WS_HEAD
from sesc._kernels import update_out as _OUT
from sesc.errors import SescInputError
from sesc.spatial import homogeneous, inverse
from sesc.tree import KinematicTree

# Output arrays of the convenience methods are free for reuse when no caller holds them nor
# any view of them. A slot is (block, CoM view, Jacobian view) of one fresh block; views of the
# views have the block as their base, so the block's count sees them. getrefcount counts its
# own argument and the local name; a view is also held by its slot, the block by its slot and
# by each of its two (or one) views. Elsewhere than CPython (no getrefcount) every call
# allocates.
_refs = getattr(sys, "getrefcount", lambda obj: -1)
_FREE_1 = 3  # a lone array in a ring list: the list, the local, the argument
_FREE_VIEW = 3  # slot tuple, local, argument
_FREE_BLOCK_2 = 5  # slot tuple, two views, local, argument
_FREE_BLOCK_1 = 4  # slot tuple, one view, local, argument


def _pair_slot(nq: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A fresh block [CoM (3) | Jacobian (3 nq)] and its two views."""
    block = np.empty(3 + 3 * nq)
    return block, block[:3], block[3:].reshape(3, nq)


_L_COM = LEVEL_COM | LEVEL_NO_POS  # the methods need no body positions
_L_BOTH = LEVEL_COM | LEVEL_JAC | LEVEL_NO_POS

# Column layout of the packed model arrays (see sesc._kernels).
MI_PARENT, MI_QIDX, MI_TYPE, MI_WIDTH = 0, 1, 2, 3
TYPE_ROOT, TYPE_REVOLUTE, TYPE_PRISMATIC = 0, 1, 2
MF_XR, MF_XP, MF_AXIS, MF_APAR, MF_R0, MF_MU = 0, 9, 12, 15, 18, 21
MF_PARENT, MF_QIDX, MF_TYPE, MF_NFRAMES, MF_WIDTH = 22, 23, 24, 25, 26
FF_R, FF_P, FF_BODY, FF_WIDTH = 0, 9, 12, 13


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.flags.writeable = False
    return a


def _readonly_view(a: np.ndarray) -> np.ndarray:
    v = a.view()
    v.flags.writeable = False
    return v


class Data:
    """Preallocated workspace for one Sesc model (not shared between threads).

    All arrays are views into one flat buffer that the next call overwrites:
    `R` (nb, 3, 3) and `p` (nb, 3) body placements in the root frame, `r` (nb, 3) SESC vectors
    at the current q, `s` (nb, 3) subtree sums of R_k r_k (m), `com` (3,) root frame,
    `com_g` (3,) gravity frame, `Jcom` (3, n), `Jcom_g` (3, n), `frame_R` (nf, 3, 3),
    `frame_p` (nf, 3) (a frame's slot is refreshed by frame_placement of that frame),
    `frame_J` (6, n) (the last frame_jacobian).
    """

    def __init__(self, model: Sesc, buf: np.ndarray | None = None):
        nb, nq, nf = model.nb, model.nq, model.nframes
        self.layout = _layout(nb, nq, nf)
        self.buf = np.zeros(self.layout["size"], dtype=np.float64) if buf is None else buf
        lay, b = self.layout, self.buf
        self.R = b[lay["R"] : lay["R"] + 9 * nb].reshape(nb, 3, 3)
        self.p = b[lay["p"] : lay["p"] + 3 * nb].reshape(nb, 3)
        self.r = b[lay["r"] : lay["r"] + 3 * nb].reshape(nb, 3)
        self.s = b[lay["s"] : lay["s"] + 3 * nb].reshape(nb, 3)
        self.com = b[lay["com"] : lay["com"] + 3]
        self.com_g = b[lay["comg"] : lay["comg"] + 3]
        self.Jcom = b[lay["J"] : lay["J"] + 3 * nq].reshape(3, nq)
        self.Jcom_g = b[lay["Jg"] : lay["Jg"] + 3 * nq].reshape(3, nq)
        self.frame_R = b[lay["fR"] : lay["fR"] + 9 * nf].reshape(nf, 3, 3)
        self.frame_p = b[lay["fp"] : lay["fp"] + 3 * nf].reshape(nf, 3)
        self.frame_J = b[lay["fJ"] : lay["fJ"] + 6 * nq].reshape(6, nq)


def _layout(nb: int, nq: int, nf: int) -> dict[str, int]:
    sizes = [
        ("R", 9 * nb),
        ("p", 3 * nb),
        ("r", 3 * nb),
        ("s", 3 * nb),
        ("com", 3),
        ("comg", 3),
        ("J", 3 * nq),
        ("Jg", 3 * nq),
        ("fR", 9 * nf),
        ("fp", 3 * nf),
        ("fJ", 6 * nq),
    ]
    out, off = {}, 0
    for key, size in sizes:
        out[key] = off
        off += size
    out["size"] = off
    return out


class Sesc:
    """Statically Equivalent Serial Chain of a kinematic tree (immutable after construction).

    Attributes: `joint_names`, `joint_types`, `nq`, `nb` (bodies), `total_mass` (kg),
    `r` ((nb, 3) SESC vectors at q = 0, metres, each in its body frame), `body_names` (the link
    naming each body's frame), `parent` (nb,), `frame_names` (every link), `root`, `lower_rad`,
    `upper_rad`, `tree`, `warnings` (the tree's).

    Methods `com`, `com_jacobian`, `com_and_jacobian` (one pass for both), `chain_points`,
    `frame_placement`, `frame_jacobian` return new arrays and are thread-safe: each thread gets
    its own internal Data (`threading.local`). `com_and_jacobian` costs within about 1.2x of the
    free functions (bench/bench_sesc.py). The free functions of `sesc` (forward_kinematics, com,
    com_jacobian, frame_placement, frame_jacobian) take a Data from `create_data()` and return
    views into it: the allocation-free hot path.
    """

    def __init__(self, tree: KinematicTree):
        self.tree = tree
        self.root = tree.root
        self.joint_names = tree.joint_names
        self.joint_types = tree.joint_types
        self.lower_rad = tree.lower_rad
        self.upper_rad = tree.upper_rad
        self.warnings = tree.warnings
        self.nq = len(tree.joint_names)
        qindex = {name: i for i, name in enumerate(tree.joint_names)}

        body_of = {tree.root: 0}
        t_body = {tree.root: np.eye(4)}  # link frame in its body frame
        body_names = [tree.root]
        parent, qidx, jtype, xform, axis = [-1], [-1], [TYPE_ROOT], [np.eye(4)], [np.zeros(3)]
        for e in tree.edges:
            j, src = e.joint, e.source
            if j.type == "fixed":
                step = j.origin if e.forward else inverse(j.origin)
                body_of[e.target] = body_of[src]
                t_body[e.target] = t_body[src] @ step
                continue
            k = len(body_names)
            body_names.append(e.target)
            body_of[e.target] = k
            parent.append(body_of[src])
            qidx.append(qindex[j.name])
            jtype.append(TYPE_PRISMATIC if j.type == "prismatic" else TYPE_REVOLUTE)
            if e.forward:
                xform.append(t_body[src] @ j.origin)
                axis.append(j.axis.copy())
                t_body[e.target] = np.eye(4)
            else:
                xform.append(t_body[src].copy())
                axis.append(-j.axis)
                t_body[e.target] = inverse(j.origin)
        nb = len(body_names)
        self.nb = nb
        self.body_names = tuple(body_names)
        self.frame_names = tree.link_names
        self._frame_index = {name: i for i, name in enumerate(self.frame_names)}

        mass = np.zeros(nb)
        mc = np.zeros((nb, 3))
        inertia = np.zeros((nb, 3, 3))
        for name, link in tree.links.items():
            k, t = body_of[name], t_body[name]
            mass[k] += link.mass_kg
            mc[k] += link.mass_kg * (t[:3, :3] @ link.com_m + t[:3, 3])
        com_body = np.where(mass[:, None] > 0, mc / np.maximum(mass, 1e-300)[:, None], 0.0)
        for name, link in tree.links.items():
            k, t = body_of[name], t_body[name]
            rot = t[:3, :3]
            d = rot @ link.com_m + t[:3, 3] - com_body[k]
            inertia[k] += rot @ link.inertia_kgm2 @ rot.T
            inertia[k] += link.mass_kg * (d @ d * np.eye(3) - np.outer(d, d))
        subtree = mass.copy()
        for k in range(nb - 1, 0, -1):
            subtree[parent[k]] += subtree[k]
        total = float(subtree[0])
        r0 = mc.copy()
        for k in range(1, nb):
            r0[parent[k]] += subtree[k] * xform[k][:3, 3]
        # a massless robot (tree.warnings says so) has no CoM: NaN rather than a made-up point
        scale = 1.0 / total if total > 0.0 else np.nan
        r0 *= scale

        mi = np.zeros((nb, MI_WIDTH), dtype=np.int64)
        mi[:, MI_PARENT], mi[:, MI_QIDX], mi[:, MI_TYPE] = parent, qidx, jtype
        mf = np.zeros((nb, MF_WIDTH))
        for k in range(nb):
            mf[k, MF_XR : MF_XR + 9] = xform[k][:3, :3].ravel()
            mf[k, MF_XP : MF_XP + 3] = xform[k][:3, 3]
            mf[k, MF_AXIS : MF_AXIS + 3] = axis[k]
            mf[k, MF_APAR : MF_APAR + 3] = xform[k][:3, :3] @ axis[k]
        mf[:, MF_R0 : MF_R0 + 3] = r0
        mf[:, MF_MU] = subtree * scale
        mf[:, MF_PARENT], mf[:, MF_QIDX], mf[:, MF_TYPE] = parent, qidx, jtype
        ff = np.zeros((len(self.frame_names), FF_WIDTH))
        for i, name in enumerate(self.frame_names):
            ff[i, FF_R : FF_R + 9] = t_body[name][:3, :3].ravel()
            ff[i, FF_P : FF_P + 3] = t_body[name][:3, 3]
            ff[i, FF_BODY] = body_of[name]
        self.nframes = len(self.frame_names)
        mf[:, MF_NFRAMES] = self.nframes  # lets the kernels check the Data buffer size

        self.total_mass = total
        self.body_mass = _readonly(mass)
        self.body_com = _readonly(com_body)
        self.body_inertia = _readonly(inertia)
        self.subtree_mass = _readonly(subtree)
        self.parent = _readonly(np.array(parent, dtype=np.int64))
        self._mi = _readonly(mi)
        # kernel inputs: private, left writeable (numba dispatch is slower on read-only arrays)
        self._mf = np.ascontiguousarray(mf)
        self._ff = np.ascontiguousarray(ff)
        self._eye = np.eye(3)
        self._tls = threading.local()

    # -- derived copies -------------------------------------------------------------------------
    def with_parameters(
        self, r: np.ndarray, mu: np.ndarray | None = None, total_mass: float = float("nan")
    ) -> Sesc:
        """A copy with other SESC vectors `r` (nb, 3, at q = 0) and, for prismatic joints,
        mass fractions `mu` (nb,) = M_sub / M (used only by prismatic bodies). Geometry is kept;
        the per-body mass properties become NaN (they no longer describe the model)."""
        r = np.asarray(r, dtype=float)
        if r.shape != (self.nb, 3):
            raise SescInputError(f"r: expected shape ({self.nb}, 3), got {r.shape}")
        new = object.__new__(Sesc)
        new.__dict__.update(self.__dict__)
        mf = self._mf.copy()
        mf[:, MF_R0 : MF_R0 + 3] = r
        if mu is not None:
            mu = np.asarray(mu, dtype=float)
            if mu.shape != (self.nb,):
                raise SescInputError(f"mu: expected shape ({self.nb},), got {mu.shape}")
            mf[:, MF_MU] = mu
        new._mf = mf
        new.total_mass = float(total_mass)
        # the per-body mass properties no longer describe this model
        for name in ("body_mass", "body_com", "body_inertia", "subtree_mass"):
            setattr(new, name, _readonly(np.full_like(getattr(self, name), np.nan)))
        new._tls = threading.local()
        return new

    @property
    def r(self) -> np.ndarray:
        """SESC vectors (nb, 3) at q = 0 in each body frame, metres (read-only)."""
        return _readonly_view(self._mf[:, MF_R0 : MF_R0 + 3])

    @property
    def mass_fraction(self) -> np.ndarray:
        """M_sub(k) / M per body (nb,)."""
        return _readonly_view(self._mf[:, MF_MU])

    def frame_id(self, link_name: str) -> int:
        """Index of the frame of link `link_name` (any link, frame-only links included)."""
        try:
            return self._frame_index[link_name]
        except (KeyError, TypeError):
            shown = ", ".join(self.frame_names[:8]) + (", ..." if self.nframes > 8 else "")
            raise SescInputError(
                f"frame {link_name!r} is not a link of the model (links: {shown})"
            ) from None

    def create_data(self) -> Data:
        """A fresh workspace for the free functions."""
        return Data(self)

    # -- convenience methods (a per-thread internal Data; results are fresh copies) -------------
    def _thread_data(self) -> Data:
        """This thread's internal Data and output rings (created on first use in the thread)."""
        try:
            return self._tls.data
        except AttributeError:
            pass
        nb, nq = self.nb, self.nq
        size = _layout(nb, nq, self.nframes)["size"]
        ws = np.zeros(WS_HEAD + 26 * nb + size)  # the model travels with the buffer
        ws[0] = nb
        ws[1:10] = np.eye(3).ravel()
        ws[WS_HEAD : WS_HEAD + 26 * nb] = self._mf.ravel()
        tls = self._tls
        # Output rings: [turn, slot, slot]. A slot's arrays are handed out again only when
        # nobody else holds them (see _free), so they never change under a caller.
        tls.both = (ws, [1, _pair_slot(nq), _pair_slot(nq)])
        tls.com = (ws, [1, np.empty(3), np.empty(3)])
        tls.jac = (ws, [1, _pair_slot(nq)[::2], _pair_slot(nq)[::2]])
        tls.data = Data(self, ws[WS_HEAD + 26 * nb :])
        return tls.data

    def com(self, q: np.ndarray, base_rotation: np.ndarray | None = None) -> np.ndarray:
        """CoM (m), root frame (eq. 7), or gravity frame A0 @ com with `base_rotation` = A0
        (eq. 11). q (n,) -> (3,); q (N, n) -> (N, 3); base_rotation (3, 3) or (N, 3, 3).
        Results are yours (see com_and_jacobian); thread-safe."""
        if base_rotation is None:
            try:
                ws, ring = self._tls.com
                k = ring[0] = 3 - ring[0]  # two arrays, used in turn
                c = ring[k]
                if _refs(c) != _FREE_1:
                    c = ring[k] = np.empty(3)
                code = _OUT(q, ws, c, _L_COM)
            except (TypeError, AttributeError):
                return self._slow("com", q, None)
            if code:
                return self._slow("com", q, None)
            return c
        return self._slow("com", q, base_rotation)

    def com_jacobian(self, q: np.ndarray, base_rotation: np.ndarray | None = None) -> np.ndarray:
        """dCoM/dq (3, n) (eq. 8/9), rotated by `base_rotation` when given; batch q (N, n) ->
        (N, 3, n). Yours (see com_and_jacobian); thread-safe. Need the CoM too?
        `com_and_jacobian` gives both from one pass."""
        if base_rotation is None:
            try:
                ws, ring = self._tls.jac
                k = ring[0] = 3 - ring[0]
                block, jac = ring[k]
                if _refs(block) != _FREE_BLOCK_1 or _refs(jac) != _FREE_VIEW:
                    block, jac = ring[k] = _pair_slot(self.nq)[::2]
                code = _OUT(q, ws, block, _L_BOTH)
            except (TypeError, AttributeError):
                return self._slow("com_jacobian", q, None)
            if code:
                return self._slow("com_jacobian", q, None)
            return jac
        return self._slow("com_jacobian", q, base_rotation)

    def com_and_jacobian(
        self, q: np.ndarray, base_rotation: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """(CoM (3,) m, dCoM/dq (3, n)) from one pass, root frame (or gravity frame with
        `base_rotation` = A0); q (N, n) -> ((N, 3), (N, 3, n)) through the batch kernel.

        The arrays are yours: no later call changes them while you (or any view of them) hold
        them. Once you let them go, a later call in the same thread may fill them again
        instead of allocating new ones (CPython's reference counts tell): a loop such as
        ``c, J = model.com_and_jacobian(q)`` allocates nothing, and costs within about 1.2x
        of the hot path `sesc.com_jacobian(model, data, q)` (bench/bench_sesc.py).
        Thread-safe: each thread has its own internal Data and arrays (`threading.local`),
        so no lock is taken and no buffer is shared."""
        if base_rotation is None:
            try:
                ws, ring = self._tls.both
                k = ring[0] = 3 - ring[0]  # two slots, used in turn
                block, c, jac = ring[k]
                if (
                    _refs(block) != _FREE_BLOCK_2
                    or _refs(c) != _FREE_VIEW
                    or (_refs(jac) != _FREE_VIEW)
                ):
                    block, c, jac = ring[k] = _pair_slot(self.nq)
                code = _OUT(q, ws, block, _L_BOTH)
            except (TypeError, AttributeError):
                return self._slow("both", q, None)
            if code:
                return self._slow("both", q, None)
            return c, jac
        return self._slow("both", q, base_rotation)

    def _slow(self, what: str, q: object, base_rotation: object):
        """Conversion, batches, rotations and the one-line errors: the free functions."""
        from sesc import algorithms as alg

        if not hasattr(self._tls, "data"):  # this thread's first call: set up, then fast path
            self._thread_data()
            method = {"com": self.com, "com_jacobian": self.com_jacobian}
            return method.get(what, self.com_and_jacobian)(q, base_rotation)
        data = self._tls.data
        if np.ndim(q) == 2:
            if what == "both":
                return alg.com_and_jacobian_batch(self, q, base_rotation)
            fn = alg.com if what == "com" else alg.com_jacobian
            return fn(self, data, q, base_rotation)
        if what == "com":
            return alg.com(self, data, q, base_rotation).copy()
        jac = alg.com_jacobian(self, data, q, base_rotation).copy()
        if what == "both":
            return (data.com_g if base_rotation is not None else data.com).copy(), jac
        return jac

    def frame_placement(self, q: np.ndarray, frame: str | int) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), p (3,)) of a link frame in the root frame at q (new arrays)."""
        from sesc.algorithms import forward_kinematics, frame_placement

        data = self._thread_data()
        forward_kinematics(self, data, q)
        rot, pos = frame_placement(self, data, frame)
        return rot.copy(), pos.copy()

    def frame_jacobian(self, q: np.ndarray, frame: str | int) -> np.ndarray:
        """(6, n) frame Jacobian at q: linear velocity of the origin, then angular, root frame."""
        from sesc.algorithms import forward_kinematics, frame_jacobian

        data = self._thread_data()
        forward_kinematics(self, data, q)
        return frame_jacobian(self, data, frame).copy()

    def chain_points(self, q: np.ndarray) -> np.ndarray:
        """Vertices (nb + 1, 3) of the equivalent serial chain in the root frame (m): the root
        origin, then cumulative sums of R_k r_k in depth-first body order; last = CoM (Fig. 10)."""
        from sesc.algorithms import forward_kinematics

        data = self._thread_data()
        forward_kinematics(self, data, q)
        w = np.einsum("kij,kj->ki", data.R, data.r)
        return np.vstack([np.zeros(3), np.cumsum(w, axis=0)])

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        del state["_tls"]  # per-thread buffers are not part of the model
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._tls = threading.local()

    def __repr__(self) -> str:
        return (
            f"Sesc(root={self.root!r}, nq={self.nq}, bodies={self.nb}, "
            f"total_mass={self.total_mass:.4f} kg)"
        )


def body_transform(model: Sesc, k: int) -> np.ndarray:
    """Constant 4x4 X_k of body k (placement of its joint frame in the parent body frame)."""
    x = model._mf[k]
    return homogeneous(x[MF_XR : MF_XR + 9].reshape(3, 3), x[MF_XP : MF_XP + 3])
