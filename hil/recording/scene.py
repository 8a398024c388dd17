"""The 3D scene from one ground-truth record: foxglove.FrameTransforms and foxglove.SceneUpdate.

Link placements come from the SESC model's forward kinematics (rooted at WAIST) at the true
joint positions, placed in the world by the true WAIST pose, so the node processes pay nothing
for the scene. Frames: ``world``, ``ramp`` and one per URDF link (a body's frame, or a link on
a fixed joint at its constant place on its body, e.g. HEAD, R_FOOT). The robot's shape (the
URDF's geometry on those frames, hil/recording/robot_shape.py) is `robot`, written once.
"""

from __future__ import annotations

import numpy as np

import sesc
from hil.recording.robot_shape import robot_entities
from hil.recording.schemas import SCENE_PRIMITIVES

ROOT = "WAIST"
_GREY = {"r": 0.6, "g": 0.6, "b": 0.65, "a": 1.0}
_RAMP = {"r": 0.55, "g": 0.45, "b": 0.3, "a": 0.6}
_RED = {"r": 0.9, "g": 0.1, "b": 0.1, "a": 1.0}
_PURPLE = {"r": 0.55, "g": 0.1, "b": 0.8, "a": 1.0}
_GREEN = {"r": 0.1, "g": 0.75, "b": 0.2, "a": 1.0}


def quat_from_matrix(R: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix."""
    m = np.asarray(R, dtype=float)
    t = np.trace(m)
    if t > 0:
        s = 2.0 * np.sqrt(t + 1.0)
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, s / 4]
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
        q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
        q[i] = s / 4
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
    q = np.asarray(q)
    return q / np.linalg.norm(q)


def _quats(R: np.ndarray) -> np.ndarray:
    """(n, 4) quaternions (x, y, z, w) of (n, 3, 3) rotation matrices."""
    return np.array([quat_from_matrix(r) for r in R])


def matrix_from_quat(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _v(p) -> dict:
    """Point / vector, 0.1 mm (the scene is for looking at; /truth has the precise values)."""
    return {"x": round(float(p[0]), 4), "y": round(float(p[1]), 4), "z": round(float(p[2]), 4)}


def _q(q) -> dict:
    return {k: round(float(v), 5) for k, v in zip("xyzw", q, strict=True)}


def _time(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


_IDENT = {"position": {"x": 0.0, "y": 0.0, "z": 0.0}, "orientation": _q((0, 0, 0, 1))}
_FOREVER = {"sec": 0, "nsec": 0}  # lifetime 0: until replaced


def _entity(ts: dict, frame_id: str, eid: str, frame_locked: bool = False, **prims) -> dict:
    """A foxglove.SceneEntity with every field the official schema requires (the primitive
    arrays not given are empty)."""
    out = {"timestamp": ts, "frame_id": frame_id, "id": eid, "lifetime": _FOREVER,
           "frame_locked": frame_locked, "metadata": []}  # fmt: skip
    for k in SCENE_PRIMITIVES:
        out[k] = prims.pop(k, [])
    if prims:
        raise KeyError(f"not a SceneEntity primitive: {sorted(prims)}")
    return out


def _line(kind: int, thickness: float, points: list, color: dict) -> dict:
    """A foxglove.LinePrimitive (0 strip, 1 loop, 2 list) of one colour, in its entity's frame."""
    return {"type": kind, "pose": _IDENT, "thickness": thickness, "scale_invariant": False,
            "points": points, "color": color, "colors": [], "indices": []}  # fmt: skip


class SceneBuilder:
    """Builds /tf and /scene messages. bus_joints: names of truth q_rad; fixed: rad of others."""

    def __init__(
        self,
        urdf_path: str,
        bus_joints: list[str],
        fixed_posture_rad: dict[str, float],
        platform_size_m=(0.6, 0.6, 0.02),
    ) -> None:
        tree = sesc.KinematicTree.from_urdf(urdf_path, root=ROOT)
        self.model = sesc.Sesc(tree)
        self.data = self.model.create_data()
        names = list(self.model.joint_names)
        self.q = np.zeros(self.model.nq)
        for j, v in fixed_posture_rad.items():
            if j in names:
                self.q[names.index(j)] = v
        self.bus_idx = np.array([names.index(j) for j in bus_joints if j in names], dtype=np.intp)
        self._bus_sel = np.array([j in names for j in bus_joints], dtype=bool)
        self.size = platform_size_m
        self.urdf_path = urdf_path
        self.fixed = self._fixed_frames(tree)

    def _fixed_frames(self, tree) -> list[tuple[str, str, dict, dict]]:
        """(link, its body, translation, rotation) of every link on a fixed joint: constant."""
        body_of = {tree.root: tree.root}
        for e in tree.edges:
            body_of[e.target] = body_of[e.source] if e.joint.type == "fixed" else e.target
        q0 = np.zeros(self.model.nq)
        out = []
        for name in self.model.frame_names:
            body = body_of[name]
            if body == name:
                continue
            Rl, pl = self.model.frame_placement(q0, name)
            Rb, pb = self.model.frame_placement(q0, body)
            out.append((name, body, _v(Rb.T @ (pl - pb)), _q(quat_from_matrix(Rb.T @ Rl))))
        return out

    def robot(self, t_ns: int) -> tuple[dict, list[str]]:
        """(foxglove.SceneUpdate of the robot's shape, warnings): the URDF's geometry, one
        entity per link locked to its frame, to be written once (topic /robot)."""
        entities, warns = robot_entities(self.urdf_path, _time(t_ns))
        return {"deletions": [], "entities": entities}, warns

    def build(self, t_ns: int, truth: dict) -> tuple[dict, dict]:
        """(FrameTransforms, SceneUpdate) messages of one truth record (hil.GroundTruth)."""
        q_bus = np.asarray(truth["q_rad"], dtype=float)
        self.q[self.bus_idx] = q_bus[self._bus_sel]
        m, d = self.model, self.data
        sesc.forward_kinematics(m, d, self.q)
        chain = m.chain_points(self.q)
        Rw = matrix_from_quat(truth["base_quat_xyzw"])
        pw = np.asarray(truth["base_pos_m"], dtype=float)
        origins = d.p @ Rw.T + pw
        chain_w = chain @ Rw.T + pw
        ts = _time(t_ns)
        roll, pitch = truth["ramp_roll_rad"], truth["ramp_pitch_rad"]
        cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
        A0 = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]) @ np.array(
            [[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]]
        )
        tfs = [
            {
                "timestamp": ts,
                "parent_frame_id": "world",
                "child_frame_id": "ramp",
                "translation": _v((0, 0, 0)),
                "rotation": _q(quat_from_matrix(A0)),
            }
        ]
        # a tf tree: world -> WAIST, then parent body -> body (constant translations compress)
        par = m.parent
        Rp = d.R[np.maximum(par, 0)]
        R_rel = np.einsum("kji,kjl->kil", Rp, d.R)
        p_rel = np.einsum("kji,kj->ki", Rp, d.p - d.p[np.maximum(par, 0)])
        R_rel[0], p_rel[0] = Rw @ d.R[0], origins[0]
        P = np.round(p_rel, 4).tolist()
        Q = np.round(_quats(R_rel), 5).tolist()
        for k, name in enumerate(m.body_names):
            tfs.append(
                {
                    "timestamp": ts,
                    "parent_frame_id": "world" if par[k] < 0 else m.body_names[par[k]],
                    "child_frame_id": name,
                    "translation": dict(zip("xyz", P[k], strict=True)),
                    "rotation": dict(zip("xyzw", Q[k], strict=True)),
                }
            )
        for name, body, p, q in self.fixed:
            tfs.append({"timestamp": ts, "parent_frame_id": body, "child_frame_id": name,
                        "translation": p, "rotation": q})  # fmt: skip
        n = A0[:, 2]
        o = np.round(origins, 4).tolist()
        bones = []
        for k in range(1, m.nb):
            bones += [
                dict(zip("xyz", o[int(par[k])], strict=True)),
                dict(zip("xyz", o[k], strict=True)),
            ]
        poly = np.asarray(truth["support_polygon_xy_m"], dtype=float).reshape(-1, 2)
        # polygon and CoM projection drawn on the ramp plane n . p = 0
        poly_pts = [_v((x, y, -(n[0] * x + n[1] * y) / n[2] + 1e-3)) for x, y in poly]
        com = np.asarray(truth["com_world_m"], dtype=float)
        proj = np.asarray(truth["com_proj_world_m"], dtype=float)
        s = self.size
        small = {"orientation": _IDENT["orientation"]}
        entities = [
            _entity(ts, "ramp", "ramp", frame_locked=True, cubes=[
                {"pose": {"position": _v((0, 0, -s[2] / 2)), **small}, "size": _v(s),
                 "color": _RAMP}]),
            _entity(ts, "world", "robot", lines=[_line(2, 0.008, bones, _GREY)]),
            _entity(ts, "world", "sesc", lines=[_line(0, 0.005, [
                dict(zip("xyz", p, strict=True)) for p in np.round(chain_w, 4).tolist()],
                _PURPLE)]),
            _entity(ts, "world", "com", spheres=[
                {"pose": {"position": _v(com), **small}, "size": _v((0.03, 0.03, 0.03)),
                 "color": _RED},
                {"pose": {"position": _v(proj), **small}, "size": _v((0.02, 0.02, 0.02)),
                 "color": _RED}],
                lines=[_line(0, 0.002, [_v(com), _v(proj)], _RED)]),
            _entity(ts, "world", "support_polygon",
                    lines=[_line(1, 0.004, poly_pts, _GREEN)] if poly_pts else []),
        ]  # fmt: skip
        return {"transforms": tfs}, {"deletions": [], "entities": entities}
