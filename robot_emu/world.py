"""PyBullet world: the HOAP-3 standing on a platform that tilts in roll and pitch.

Per 1 ms cycle the device node calls, in order::

    world.set_joint_targets(q_rad)   # (21,) bus joints, rad (the servo bank's output)
    world.step()                     # ramp drive + servos + physics, one dt_s
    world.sense()  -> SensorReadings # raw counts + SI (call once per step: sensors have state)
    world.truth()  -> GroundTruth    # simulator ground truth, never on the bus

World frame: z up (against gravity), x forward of the robot at start. The ramp pivot (both tilt
axes) is the world origin, on the platform top surface under the centre of the feet. Platform
orientation relative to the world: A0 = Rx(roll) @ Ry(pitch) (roll joint about world x, then
pitch joint about the rolled y). Each World owns its own PyBullet physics client.
"""

from __future__ import annotations

import contextlib
import math
import os
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

import sesc
from robot_emu import HOAP3_URDF, hoap3
from robot_emu import _kernels as _k
from robot_emu._pybullet import connect as pb_connect
from robot_emu._pybullet import pb
from robot_emu.actuators import ServoConfig
from robot_emu.ramp import DEFAULT_RAMP, RampProfile, parse_ramp
from robot_emu.sensors import IMU_POS_CHEST_M, SensorConfig, SensorReadings, SensorSuite

GRAVITY_MPS2 = 9.81
#: World.truth checks its CoM against PyBullet's link states every this many steps.
TRUTH_CHECK_EVERY = 100
_MAX_CONTACTS = 64  # contact points read per step (8 when standing)
_RAMP_BLOCK = 100  # profile samples evaluated at once (vectorised; small: no stall at 1 kHz)
# Foot frame axes at q = 0 in the world/ramp frame: x = sole normal (up), y = -y, z = forward.
_R_FOOT_LEVEL = np.array([[0.0, 0.0, 1.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0]])
_SOLE_CORNERS_LIST = [
    (0.0, sy * hoap3.SOLE_WIDTH_M / 2, sz * hoap3.SOLE_LENGTH_M / 2)
    for sz in (1, -1)
    for sy in (1, -1)
]
_SOLE_CORNERS_FOOT = np.array(
    [
        [0.0, sy * hoap3.SOLE_WIDTH_M / 2, sz * hoap3.SOLE_LENGTH_M / 2]
        for sz in (1, -1)
        for sy in (1, -1)
    ]
)


#: A foot counts as in contact (support polygon, stability margin, CoM error reference) while a
#: point of its sole is within this distance of the platform (m), loaded or not. Measured: the
#: body rocking after a 0.1 s controller gap unloads a sole for 10-20 ms; with normal force as
#: the only criterion the support polygon shrank to one foot and the CoM "left" it by 8 mm.
FOOT_CONTACT_TOLERANCE_M = 0.001


@dataclass(frozen=True)
class SolverConfig:
    """Physics settings (see bench/bench_world.py for their cost and accuracy).

    num_solver_iterations: PyBullet constraint solver iterations per step.
    merge_fixed_links: load with URDF_MERGE_FIXED_LINKS (frame-only links folded into their
        parents: fewer bodies in the articulated solver; frames are still available).
    foot_friction: Coulomb friction coefficient of soles and platform [EST].
    collide_non_feet: other links collide with the platform too (needed for the "non-foot link
        touches the ramp" fall criterion); False filters those pairs out.
    """

    num_solver_iterations: int = 20
    merge_fixed_links: bool = False
    foot_friction: float = 1.0
    #: PyBullet friction anchors on soles and platform: static friction without creep. Without
    #: them the soles creep downhill under the small vibrations of a controlled stance (20 mm in
    #: 10 s at 10 deg measured; 1 mm with anchors).
    friction_anchor: bool = True
    collide_non_feet: bool = True
    contact_erp: float = 0.2
    platform_size_m: tuple[float, float, float] = (0.6, 0.6, 0.02)
    platform_mass_kg: float = 10.0
    ramp_max_torque_nm: float = 5000.0
    ramp_position_gain: float = 1.0
    ramp_velocity_gain: float = 1.0

    def __post_init__(self) -> None:
        if int(self.num_solver_iterations) != self.num_solver_iterations or not (
            1 <= self.num_solver_iterations <= 1000
        ):
            raise ValueError(
                f"SolverConfig.num_solver_iterations={self.num_solver_iterations!r}: "
                "accepted integer 1..1000"
            )
        if not self.foot_friction > 0:
            raise ValueError(f"SolverConfig.foot_friction={self.foot_friction!r}: accepted > 0")


@dataclass(frozen=True)
class WorldConfig:
    """Everything that defines a run. Same config and inputs -> identical states, bit for bit.

    ramp: a RampProfile or a spec string (parsed with ``seed``), see robot_emu.ramp.
    settle_s: servos hold DEFAULT_POSTURE_RAD (ramp held at its t = 0 pose) this long before
        cycle 0.
    mass_error, com_error_m: model error of the robot (the truth; a controller keeps reading the
        nominal URDF): each link's mass is scaled by 1 + U(-mass_error, mass_error) (inertia
        with it) and its CoM moved by U(-com_error_m, com_error_m) per axis (m, link frame),
        drawn from ``seed`` (see perturb_urdf). 0 = the nominal URDF.
    """

    seed: int = 0
    dt_s: float = 0.001
    ramp: RampProfile | str = DEFAULT_RAMP
    gui: bool = False
    solver: SolverConfig = field(default_factory=SolverConfig)
    sensors: SensorConfig = field(default_factory=SensorConfig)
    servo: ServoConfig = field(default_factory=ServoConfig)
    settle_s: float = 0.5
    mass_error: float = 0.0
    com_error_m: float = 0.0

    def __post_init__(self) -> None:
        if not (isinstance(self.mass_error, int | float) and 0.0 <= self.mass_error < 1.0):
            raise ValueError(f"WorldConfig.mass_error={self.mass_error!r}: accepted 0 <= x < 1")
        if not (isinstance(self.com_error_m, int | float) and 0.0 <= self.com_error_m <= 0.05):
            raise ValueError(f"WorldConfig.com_error_m={self.com_error_m!r}: accepted 0..0.05 m")
        if not (math.isfinite(self.dt_s) and 1e-4 <= self.dt_s <= 0.01):
            raise ValueError(f"WorldConfig.dt_s={self.dt_s!r}: accepted 1e-4..0.01 s")
        if not (math.isfinite(self.settle_s) and self.settle_s >= 0):
            raise ValueError(f"WorldConfig.settle_s={self.settle_s!r}: accepted >= 0 s")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int | np.integer):
            raise ValueError(f"WorldConfig.seed={self.seed!r}: accepted a non-negative int")
        if self.seed < 0:
            raise ValueError(f"WorldConfig.seed={self.seed!r}: accepted a non-negative int")


#: An explicit-PD arm joint moving this far (rad) from the posture its gain caps were computed
#: at has them recomputed (World._refresh_pd_caps).
PD_CAP_REFRESH_RAD = math.radians(3.0)


class _lazy:
    """Compute-once attribute (like functools.cached_property, without its lock)."""

    def __init__(self, f) -> None:
        self.f, self.name = f, f.__name__
        self.__doc__ = f.__doc__

    def __get__(self, obj, cls=None):
        if obj is None:
            return self
        v = self.f(obj)
        obj.__dict__[self.name] = v
        return v


class GroundTruth:
    """Simulator ground truth after one step (world frame unless said; never on the bus).

    World.truth() only snapshots raw simulator state (cheap); every field below is computed
    on first access and cached, so unused fields cost nothing. FIELDS lists them all.

    t_s; ramp_roll_rad, ramp_pitch_rad, ramp_roll_rate_radps, ramp_pitch_rate_radps: measured
        platform joints; A0 (3, 3) = Rx(roll) @ Ry(pitch), platform orientation in the world.
    com_world_m (3,): whole-body CoM: the true model's SESC (eq. 7) at PyBullet's joint
        positions and base pose, which equals sum m_i p_com_i / M over PyBullet's link CoM
        positions to round-off (World.housekeeping checks it every TRUTH_CHECK_EVERY steps).
    com_proj_xy_m (2,): gravity (vertical) projection of the CoM, in world XY; the vertical line
        through the CoM meets the ramp plane at com_proj_world_m (3,), whose XY it equals.
    com_height_above_ramp_m: distance of the CoM from the ramp plane (along its normal).
    base_pos_m, base_quat_xyzw: WAIST frame pose; chest_quat_xyzw, chest_R: CHEST frame
        orientation; trunk_tilt_rad: angle of the CHEST z axis from the vertical.
    foot_pos_m (2, 3), foot_pos_ramp_m (2, 3): R, L foot frame origins in the world and in the
        platform frame (for slip).
    foot_contact (2,): foot touches the platform with positive normal force.
    support_polygon_xy_m (k, 2): CCW convex hull of the sole corners of the feet in contact,
        world XY; empty (0, 2) when no foot touches.
    stability_margin_m: signed distance of com_proj_xy_m to the polygon edge (negative outside,
        NaN without contact).
    fell, fell_reason: trunk tilt > 45 deg, or a non-foot link touches the ramp, or the CoM is
        less than 0.15 m above the ramp plane ("" when not fallen).
    q_rad, qd_radps (21,): true bus joint positions / velocities (Fujitsu ID order).
    gyro_true_radps, accel_true_mps2 (3,): true IMU angular velocity and specific force (IMU
        frame); fsr_true_n (8,): true FSR forces (sensor order of SensorReadings).
    """

    FIELDS = (
        "t_s",
        "ramp_roll_rad",
        "ramp_pitch_rad",
        "ramp_roll_rate_radps",
        "ramp_pitch_rate_radps",
        "A0",
        "com_world_m",
        "com_proj_xy_m",
        "com_proj_world_m",
        "com_height_above_ramp_m",
        "base_pos_m",
        "base_quat_xyzw",
        "chest_quat_xyzw",
        "chest_R",
        "trunk_tilt_rad",
        "foot_pos_m",
        "foot_pos_ramp_m",
        "foot_contact",
        "sole_corners_xy_m",
        "support_polygon_xy_m",
        "stability_margin_m",
        "fell",
        "fell_reason",
        "q_rad",
        "qd_radps",
        "gyro_true_radps",
        "accel_true_mps2",
        "fsr_true_n",
    )

    def __init__(
        self,
        static: _TruthStatic,
        t_s: float,
        state: np.ndarray,
        derived: np.ndarray,
        points: np.ndarray,
        q_bus: np.ndarray,
        qd_bus: np.ndarray,
        waist: Callable[[], tuple[np.ndarray, np.ndarray]],
    ) -> None:
        # state, derived: snapshots of World's vectors (robot_emu._kernels layouts); points:
        # the contact points of this step, one row each (foot, foot-frame x y z, force)
        self._s, self.t_s, self._d, self._points = static, t_s, derived, points
        o = static.ramp_offset
        (
            self.ramp_roll_rad,
            self.ramp_pitch_rad,
            self.ramp_roll_rate_radps,
            self.ramp_pitch_rate_radps,
        ) = state[o : o + 4].tolist()
        self._state = state
        self._waist_of = waist
        self.q_rad, self.qd_radps = q_bus, qd_bus

    def as_dict(self) -> dict:
        """All fields (computes the lazy ones)."""
        return {k: getattr(self, k) for k in self.FIELDS}

    @_lazy
    def com_world_m(self) -> np.ndarray:
        return self._d[_k.D_COM : _k.D_COM + 3].copy()

    @_lazy
    def A0(self) -> np.ndarray:
        return self._d[_k.D_A0 : _k.D_A0 + 9].reshape(3, 3).copy()

    @_lazy
    def com_proj_xy_m(self) -> np.ndarray:
        return self._d[_k.D_COM : _k.D_COM + 2].copy()

    @_lazy
    def com_proj_world_m(self) -> np.ndarray:
        n, (x, y, _) = self.A0[:, 2], self.com_world_m
        # the ramp plane n . p = 0 passes through the world origin (the tilt pivot)
        return np.array([x, y, -(n[0] * x + n[1] * y) / n[2]])

    @_lazy
    def com_height_above_ramp_m(self) -> float:
        return float(self.A0[:, 2] @ self.com_world_m)

    @_lazy
    def _waist(self) -> tuple[np.ndarray, np.ndarray]:
        return self._waist_of()

    @_lazy
    def base_pos_m(self) -> np.ndarray:
        return self._waist[0]

    @_lazy
    def base_quat_xyzw(self) -> np.ndarray:
        return np.array(_quat_from_matrix(self._waist[1]))

    @_lazy
    def chest_R(self) -> np.ndarray:
        return self._d[_k.D_R : _k.D_R + 9].reshape(3, 3).copy()

    @_lazy
    def chest_quat_xyzw(self) -> np.ndarray:
        return np.array(_quat_from_matrix(self.chest_R))

    @_lazy
    def trunk_tilt_rad(self) -> float:
        return math.acos(max(-1.0, min(1.0, float(self._d[_k.D_R + 8]))))

    @_lazy
    def gyro_true_radps(self) -> np.ndarray:
        return self._d[_k.D_W : _k.D_W + 3].copy()

    @_lazy
    def accel_true_mps2(self) -> np.ndarray:
        return self._d[_k.D_A : _k.D_A + 3].copy()

    @_lazy
    def fsr_true_n(self) -> np.ndarray:
        return self._d[_k.D_FSR : _k.D_FSR + 8].copy()

    def trace_values(self) -> list[float]:
        """[R foot x, y, z, L foot x, y, z (platform frame), CoM x, y, z (world)] in m: what
        robot_emu.trace reads every cycle, in one list."""
        return self._d[_k.D_FOOT_RAMP : _k.D_FOOT_RAMP + 9].tolist()

    @_lazy
    def foot_pos_m(self) -> np.ndarray:
        """(2, 3) R, L foot frame origins, world frame."""
        d = self._d[_k.D_FEET : _k.D_FEET + 24].reshape(2, 12)
        return d[:, :3].copy()

    @_lazy
    def _feet(self) -> list[tuple[tuple, tuple]]:
        """R, L foot frames: (origin, row-major rotation) tuples (world frame)."""
        d = self._d[_k.D_FEET : _k.D_FEET + 24].tolist()
        return [(tuple(d[0:3]), tuple(d[3:12])), (tuple(d[12:15]), tuple(d[15:24]))]

    @_lazy
    def foot_pos_ramp_m(self) -> np.ndarray:
        return self._d[_k.D_FOOT_RAMP : _k.D_FOOT_RAMP + 6].reshape(2, 3).copy()

    @_lazy
    def foot_contact(self) -> np.ndarray:
        """Per foot (R, L): loaded, or a sole point within FOOT_CONTACT_TOLERANCE_M of the
        platform (a foot unloaded for a few ms by the body's rocking still supports it)."""
        d = self._d
        return np.array([d[_k.D_LOADED + f] > 0 or d[_k.D_NEAR + f] > 0 for f in (0, 1)])

    @_lazy
    def _corners(self) -> list[tuple[float, float]]:
        out = []
        feet = self._d[_k.D_FEET : _k.D_FEET + 24].tolist()
        for f, c in enumerate(self.foot_contact):
            if c:
                p, R = feet[12 * f : 12 * f + 3], feet[12 * f + 3 : 12 * f + 12]
                for _, y, z in _SOLE_CORNERS_LIST:  # corner = p + R @ (0, y, z), world XY
                    out.append((p[0] + R[1] * y + R[2] * z, p[1] + R[4] * y + R[5] * z))
        return out

    @_lazy
    def sole_corners_xy_m(self) -> np.ndarray:
        """(4 per foot in contact, 2) sole corners, world XY."""
        return np.array(self._corners, dtype=float).reshape(-1, 2)

    @_lazy
    def _hull(self) -> list[tuple[float, float]]:
        return _hull(self._corners)

    @_lazy
    def support_polygon_xy_m(self) -> np.ndarray:
        return np.array(self._hull, dtype=float).reshape(-1, 2)

    @_lazy
    def stability_margin_m(self) -> float:
        x, y = self.com_proj_xy_m.tolist()
        return _signed_distance(x, y, self._hull)

    @_lazy
    def fell_reason(self) -> str:
        if self.trunk_tilt_rad > math.radians(45.0):
            return "trunk tilt > 45 deg"
        if self._d[_k.D_OTHER] > 0:
            return "non-foot link touches the ramp"
        if self.com_height_above_ramp_m < 0.15:
            return "CoM < 0.15 m above the ramp"
        return ""

    @_lazy
    def fell(self) -> bool:
        return bool(self.fell_reason)


@dataclass(frozen=True)
class _TruthStatic:
    masses: np.ndarray
    total_mass: float
    ramp_offset: int  # of the platform angles in the state vector


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def ramp_orientation(roll_rad: float, pitch_rad: float) -> np.ndarray:
    """A0 = Rx(roll) @ Ry(pitch): platform orientation in the world frame (3, 3)."""
    cr, sr, cp, sp = (
        math.cos(roll_rad),
        math.sin(roll_rad),
        math.cos(pitch_rad),
        math.sin(pitch_rad),
    )
    return np.array([[cp, 0.0, sp], [sr * sp, cr, -sr * cp], [-cr * sp, sr, cr * cp]])


def _mat(quat: tuple[float, ...]) -> np.ndarray:
    return np.array(pb.getMatrixFromQuaternion(quat)).reshape(3, 3)


def _rpy_matrix(r: float, p: float, y: float) -> np.ndarray:
    cz, sz = math.cos(y), math.sin(y)
    rz = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    return rz @ rot_y(p) @ rot_x(r)


def _urdf_parent_offsets(path: str) -> dict[str, tuple[str, np.ndarray, np.ndarray, bool]]:
    """child link -> (parent link, origin xyz, origin rotation, joint is fixed)."""
    out = {}
    for j in ET.parse(path).getroot().iter("joint"):
        o = j.find("origin")
        xyz = np.array(
            [float(v) for v in (o.get("xyz", "0 0 0") if o is not None else "0 0 0").split()]
        )
        rpy = [float(v) for v in (o.get("rpy", "0 0 0") if o is not None else "0 0 0").split()]
        parent, child = j.find("parent"), j.find("child")
        assert parent is not None and child is not None
        out[child.get("link", "")] = (
            parent.get("link", ""),
            xyz,
            _rpy_matrix(*rpy),
            j.get("type") == "fixed",
        )
    return out


@contextlib.contextmanager
def _quiet_stdout():
    """Silence PyBullet's C-level prints (URDF merge log) while loading."""
    try:
        fd = os.dup(1)
    except OSError:
        yield
        return
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)
        os.close(devnull)


def _hull(points: list[tuple[float, float]]) -> list[tuple[float, float]]:
    """Counter-clockwise convex hull of 2D points (monotone chain, pure Python)."""
    p = sorted(set(points))
    if len(p) <= 2:
        return p
    out = []
    for seq in (p, p[::-1]):
        chain: list = []
        for q in seq:
            while len(chain) >= 2:
                (ox, oy), (ax, ay) = chain[-2], chain[-1]
                if (ax - ox) * (q[1] - oy) - (ay - oy) * (q[0] - ox) > 0:
                    break
                chain.pop()
            chain.append(q)
        out += chain[:-1]
    return out


def _convex_hull(pts: np.ndarray) -> np.ndarray:
    """Counter-clockwise convex hull (k, 2) of 2D points (n, 2)."""
    return np.array(
        _hull([tuple(q) for q in np.asarray(pts, dtype=float).tolist()]), dtype=float
    ).reshape(-1, 2)


def _signed_distance(px: float, py: float, poly: list) -> float:
    n = len(poly)
    if n == 0:
        return float("nan")
    inside = n >= 3
    d_in = math.inf
    d_out = math.inf
    for i in range(n if n >= 3 else max(1, n - 1)):
        ax, ay = poly[i]
        bx, by = poly[(i + 1) % n]
        ex, ey = bx - ax, by - ay
        L2 = ex * ex + ey * ey
        if n >= 3:
            d = (ex * (py - ay) - ey * (px - ax)) / math.sqrt(L2)
            if d < 0:
                inside = False
            d_in = min(d_in, d)
        t = 0.0 if L2 == 0 else min(1.0, max(0.0, ((px - ax) * ex + (py - ay) * ey) / L2))
        d_out = min(d_out, math.hypot(ax + t * ex - px, ay + t * ey - py))
    return d_in if inside else -d_out


def signed_distance_to_polygon(p: np.ndarray, poly: np.ndarray) -> float:
    """Signed distance (m) of 2D point p to a CCW convex polygon: > 0 inside, < 0 outside,
    NaN for an empty polygon."""
    return _signed_distance(float(p[0]), float(p[1]), np.asarray(poly).tolist())


_MODEL_ERROR_STREAM = 0x6D6F64656C  # spawn key of the model-error draws ("model")


def perturb_urdf(text: str, seed: int, mass_error: float, com_error_m: float) -> str:
    """URDF text with each link's inertial perturbed (the emulator's true model).

    Per link, in document order, from numpy's Generator seeded by (seed, a fixed stream key,
    independent of the sensor streams): mass *= 1 + U(-mass_error, mass_error), the inertia
    tensor scaled with it, and the CoM origin moved by U(-com_error_m, com_error_m) per axis
    (m, in the inertial origin's frame). Geometry, joints and collisions are untouched.
    """
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(_MODEL_ERROR_STREAM,)))
    root = ET.fromstring(text)
    for link in root.iter("link"):
        inertial = link.find("inertial")
        if inertial is None:
            continue
        scale = 1.0 + mass_error * rng.uniform(-1.0, 1.0)
        shift = com_error_m * rng.uniform(-1.0, 1.0, 3)
        mass = inertial.find("mass")
        if mass is not None:
            mass.set("value", repr(float(mass.get("value", "0")) * scale))
        inertia = inertial.find("inertia")
        if inertia is not None:
            for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
                if k in inertia.attrib:
                    inertia.set(k, repr(float(inertia.get(k)) * scale))
        origin = inertial.find("origin")
        if origin is None:
            origin = ET.SubElement(inertial, "origin")
        xyz = np.array([float(v) for v in origin.get("xyz", "0 0 0").split()]) + shift
        origin.set("xyz", " ".join(repr(float(v)) for v in xyz))
    return ET.tostring(root, encoding="unicode")


class World:
    """HOAP-3 on a tilting platform, in its own PyBullet client (DIRECT unless config.gui)."""

    def __init__(self, config: WorldConfig | None = None) -> None:
        self.config = cfg = config or WorldConfig()
        self.dt_s = cfg.dt_s
        self.ramp: RampProfile = (
            parse_ramp(cfg.ramp, cfg.seed) if isinstance(cfg.ramp, str) else cfg.ramp
        )
        self._cid = pb_connect(pb.GUI if cfg.gui else pb.DIRECT)
        if self._cid < 0:
            raise RuntimeError("PyBullet: cannot connect a physics client")
        self.reset()

    def reset(self) -> None:
        """Rebuild the world to cycle 0: exactly the state of a freshly constructed World
        (physics rebuilt, sensors re-seeded, robot placed and settled, t = 0)."""
        cfg, c = self.config, self._cid
        if c < 0:
            raise RuntimeError("World.reset: the world is closed")
        pb.resetSimulation(physicsClientId=c)
        pb.setGravity(0, 0, -GRAVITY_MPS2, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            fixedTimeStep=cfg.dt_s,
            numSolverIterations=int(cfg.solver.num_solver_iterations),
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            contactERP=cfg.solver.contact_erp,
            physicsClientId=c,
        )
        self._build_ramp()
        self._load_robot()
        seq = np.random.SeedSequence(int(cfg.seed))
        self.sensors = SensorSuite(cfg.sensors, seq.spawn(1)[0])
        self._wp = self._world_params()
        self._k = 0
        self._ramp_block_start = -1
        self._ramp_next: tuple[int, list] | None = None
        self._check_due = False
        self._reset_pose_and_settle()

    # ------------------------------------------------------------------ construction

    def _build_ramp(self) -> None:
        c, s = self._cid, self.config.solver
        hx, hy, hz = (v / 2.0 for v in s.platform_size_m)
        box = pb.createCollisionShape(
            pb.GEOM_BOX,
            halfExtents=[hx, hy, hz],
            collisionFramePosition=[0, 0, -hz],
            physicsClientId=c,
        )
        vis = -1
        if self.config.gui:
            vis = pb.createVisualShape(
                pb.GEOM_BOX,
                halfExtents=[hx, hy, hz],
                visualFramePosition=[0, 0, -hz],
                rgbaColor=[0.6, 0.6, 0.7, 1],
                physicsClientId=c,
            )
        self.ramp_id = pb.createMultiBody(
            baseMass=0.0,
            basePosition=[0, 0, 0],
            linkMasses=[1.0, s.platform_mass_kg],
            linkCollisionShapeIndices=[-1, box],
            linkVisualShapeIndices=[-1, vis],
            linkPositions=[[0, 0, 0], [0, 0, 0]],
            linkOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
            linkInertialFramePositions=[[0, 0, 0], [0, 0, -hz]],
            linkInertialFrameOrientations=[[0, 0, 0, 1], [0, 0, 0, 1]],
            linkParentIndices=[0, 1],
            linkJointTypes=[pb.JOINT_REVOLUTE, pb.JOINT_REVOLUTE],
            linkJointAxis=[[1, 0, 0], [0, 1, 0]],
            useMaximalCoordinates=False,
            physicsClientId=c,
        )
        pb.changeDynamics(
            self.ramp_id, 0, localInertiaDiagonal=[0.01, 0.01, 0.01], physicsClientId=c
        )
        pb.changeDynamics(
            self.ramp_id,
            1,
            lateralFriction=s.foot_friction,
            frictionAnchor=int(s.friction_anchor),
            physicsClientId=c,
        )
        pb.changeDynamics(
            self.ramp_id, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=c
        )
        self.platform_link = 1

    def _load_robot(self) -> None:
        c, s = self._cid, self.config.solver
        flags = pb.URDF_USE_INERTIA_FROM_FILE
        if s.merge_fixed_links:
            flags |= pb.URDF_MERGE_FIXED_LINKS
        cfg = self.config
        with contextlib.ExitStack() as stack:
            path = HOAP3_URDF
            if cfg.mass_error or cfg.com_error_m:  # the true model differs from the URDF
                with open(HOAP3_URDF, encoding="utf-8") as f:
                    text = perturb_urdf(f.read(), cfg.seed, cfg.mass_error, cfg.com_error_m)
                tmp = stack.enter_context(
                    tempfile.NamedTemporaryFile("w", suffix=".urdf", prefix="hoap3-true-")
                )
                tmp.write(text)
                tmp.flush()
                path = tmp.name
            with _quiet_stdout():
                self.robot_id = pb.loadURDF(
                    path, [0, 0, 0.5], flags=flags, useFixedBase=False, physicsClientId=c
                )
            # The true model's SESC (rooted at the URDF root, PyBullet's base link): the whole-
            # body CoM (and the WAIST pose) from the joint states and the base pose, instead of
            # every link's state.
            self._com_model = sesc.Sesc(sesc.KinematicTree.from_urdf(path))
        rid = self.robot_id
        n = pb.getNumJoints(rid, physicsClientId=c)
        self._n_links = n
        joint_index, link_index = {}, {}
        for i in range(n):
            info = pb.getJointInfo(rid, i, physicsClientId=c)
            joint_index[info[1].decode()] = i
            link_index[info[12].decode()] = i
        self.joint_index = joint_index
        self.link_index = link_index
        self._bus_idx = [joint_index[j] for j in hoap3.BUS_JOINTS]
        # movable joints in PyBullet index order = DOF order of calculateMassMatrix
        self._movable = sorted(hoap3.MOVABLE_JOINTS, key=lambda j: joint_index[j])
        self._movable_idx = [joint_index[j] for j in self._movable]
        self._bus_pos_in_movable = np.array([self._movable.index(j) for j in hoap3.BUS_JOINTS])
        m = self._com_model
        if sorted(m.joint_names) != sorted(self._movable):
            raise RuntimeError("World: the URDF's SESC and PyBullet disagree on the joints")
        self._com_q_pos = np.array([self._movable.index(j) for j in m.joint_names], dtype=np.intp)
        self._com_data = m.create_data()
        self.truth_com_check_m = 0.0
        """Largest |SESC CoM - PyBullet link-state CoM| seen by World.truth's checks (m)."""
        limits = (
            hoap3.PEAK_TORQUE_NM
            if self.config.servo.torque_limit == "peak"
            else hoap3.CONTINUOUS_TORQUE_NM
        )
        self._forces = [limits[j] * self.config.servo.torque_scale for j in self._movable]
        self._force_arr = np.array(self._forces)
        self._masses = np.array(
            [pb.getDynamicsInfo(rid, i, physicsClientId=c)[0] for i in range(-1, n)]
        )
        self.total_mass_kg = float(self._masses.sum())
        bi = pb.getDynamicsInfo(rid, -1, physicsClientId=c)
        self._base_inertial_pos = np.array(bi[3])
        self._base_inertial_R = _mat(bi[4])

        # Named frames (possibly merged links): name -> (pybullet link index or -1, pos, R).
        offsets = _urdf_parent_offsets(HOAP3_URDF)

        def resolve(name: str) -> tuple[int, np.ndarray, np.ndarray]:
            if name in link_index:
                return link_index[name], np.zeros(3), np.eye(3)
            if name == "base_link":
                return -1, np.zeros(3), np.eye(3)
            parent, xyz, R, fixed = offsets[name]
            assert fixed, name
            li, p0, R0 = resolve(parent)
            return li, p0 + R0 @ xyz, R0 @ R

        self._frames = {name: resolve(name) for name in ("WAIST", "CHEST", "R_FOOT", "L_FOOT")}
        self._foot_link = [self._frames[f][0] for f in hoap3.FOOT_LINKS]
        self._chest_link = self._frames["CHEST"][0]
        assert np.allclose(self._frames["CHEST"][1], 0) and np.allclose(
            self._frames["CHEST"][2], np.eye(3)
        )
        pb.changeDynamics(rid, -1, linearDamping=0.0, angularDamping=0.0, physicsClientId=c)
        for li in self._foot_link:
            pb.changeDynamics(
                rid,
                li,
                lateralFriction=s.foot_friction,
                frictionAnchor=int(s.friction_anchor),
                physicsClientId=c,
            )
        if not s.collide_non_feet:
            for li in range(-1, n):
                if li not in self._foot_link:
                    pb.setCollisionFilterPair(
                        rid, self.ramp_id, li, self.platform_link, 0, physicsClientId=c
                    )
        self._all_links = list(range(n))
        self._tracked_links = [self._chest_link, *self._foot_link]
        self._foot_offsets = [
            (
                tuple(self._frames[f][1].tolist()),
                None if np.allclose(self._frames[f][2], np.eye(3)) else self._frames[f][2],
            )
            for f in hoap3.FOOT_LINKS
        ]
        self._imu_pos_chest = tuple(IMU_POS_CHEST_M)
        # state after a step (_kernels.state_size / N_DERIVED; _post_step fills them)
        self._n_movable = nm = len(self._movable)
        self._state = np.zeros(_k.state_size(nm))
        self._derived = np.zeros(_k.N_DERIVED)
        self._v_prev = np.zeros(3)
        self._v_valid = False
        self._truth_static = _TruthStatic(self._masses, self.total_mass_kg, 2 * nm + 30)
        self._points = np.zeros((_MAX_CONTACTS, _k.POINT_WIDTH))
        self._no_contacts = np.zeros((0, _k.CONTACT_WIDTH))
        self._contact_rows = np.zeros(_MAX_CONTACTS * _k.CONTACT_WIDTH)
        self._q_model = np.zeros(len(self._com_q_pos))
        self._R_base = np.zeros((3, 3))

    def _world_params(self) -> np.ndarray:
        """The constant inputs of _kernels.derive_state (layout W_* there)."""
        wp = np.zeros(_k.N_WORLD_PARAMS)
        wp[_k.W_IMU : _k.W_IMU + 3] = IMU_POS_CHEST_M
        for i, f in enumerate(hoap3.FOOT_LINKS):
            wp[_k.W_FOOT_P + 3 * i : _k.W_FOOT_P + 3 * i + 3] = self._frames[f][1]
            wp[_k.W_FOOT_R + 9 * i : _k.W_FOOT_R + 9 * i + 9] = np.ravel(self._frames[f][2])
        wp[_k.W_BASE_P : _k.W_BASE_P + 3] = self._base_inertial_pos
        wp[_k.W_BASE_R : _k.W_BASE_R + 9] = self._base_inertial_R.ravel()
        fsr = self.sensors.fsr
        wp[_k.W_FSR], wp[_k.W_FSR + 1] = fsr.rear_m, fsr.front_m - fsr.rear_m
        wp[_k.W_FSR + 2 : _k.W_FSR + 6] = (*fsr.lateral_m["R"], *fsr.lateral_m["L"])
        wp[_k.W_FEET_LINK : _k.W_FEET_LINK + 2] = self._foot_link
        wp[_k.W_TOL], wp[_k.W_DT], wp[_k.W_G] = FOOT_CONTACT_TOLERANCE_M, self.dt_s, GRAVITY_MPS2
        wp[_k.W_COMG] = self._com_data.layout["comg"]
        return wp

    # ------------------------------------------------------------------ frames

    def _base_frame(self) -> tuple[np.ndarray, np.ndarray]:
        """URDF frame of the PyBullet base link (not its inertial frame) in the world."""
        pos, orn = pb.getBasePositionAndOrientation(self.robot_id, physicsClientId=self._cid)
        R_in = _mat(orn)
        R = R_in @ self._base_inertial_R.T
        return np.array(pos) - R @ self._base_inertial_pos, R

    def _link_frame(self, li: int) -> tuple[np.ndarray, np.ndarray]:
        if li < 0:
            return self._base_frame()
        ls = pb.getLinkState(self.robot_id, li, physicsClientId=self._cid)
        return np.array(ls[4]), _mat(ls[5])

    def frame_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        """World pose (position m, rotation 3x3) of a URDF link frame: WAIST, CHEST, R_FOOT,
        L_FOOT."""
        li, p, R = self._frames[name]
        P, Rl = self._link_frame(li)
        return P + Rl @ p, Rl @ R

    # ------------------------------------------------------------------ reset

    def _set_robot_q(self, q: dict[str, float]) -> None:
        for j, v in q.items():
            pb.resetJointState(
                self.robot_id, self.joint_index[j], v, 0.0, physicsClientId=self._cid
            )

    def _reset_pose_and_settle(self) -> None:
        c, rid = self._cid, self.robot_id
        r0, p0, _, _ = self.ramp(0.0)
        for ji, a in ((0, r0), (1, p0)):
            pb.resetJointState(self.ramp_id, ji, a, 0.0, physicsClientId=c)
        self._set_robot_q(dict(hoap3.DEFAULT_POSTURE_RAD))
        pb.resetBasePositionAndOrientation(rid, [0, 0, 0.5], [0, 0, 0, 1], physicsClientId=c)
        # Rigidly rotate the standing robot so its soles lie flat on the platform at t = 0.
        pr, Rr = self.frame_pose("R_FOOT")
        pl, _ = self.frame_pose("L_FOOT")
        A0 = ramp_orientation(r0, p0)
        C = A0 @ _R_FOOT_LEVEL @ Rr.T
        mid = 0.5 * (pr + pl)
        pos, orn = pb.getBasePositionAndOrientation(rid, physicsClientId=c)
        new_pos = C @ (np.array(pos) - mid) + A0[:, 2] * 1e-4
        new_R = C @ _mat(orn)
        pb.resetBasePositionAndOrientation(
            rid, new_pos.tolist(), _quat_from_matrix(new_R), physicsClientId=c
        )
        self._targets_all = np.array([hoap3.DEFAULT_POSTURE_RAD[j] for j in self._movable])
        self._targets_list: list[float] | None = None  # _targets_all as a list, when current
        self._ramp_targets: list | None = None  # set_joint_targets(..., over_steps > 1)
        self._targets_dirty = True
        self._init_servo_gains()
        self._read_joints()
        self._apply_robot_targets()
        n_settle = int(round(self.config.settle_s / self.dt_s))
        for _ in range(n_settle):
            self._drive_ramp(r0, p0, 0.0, 0.0)
            self._apply_robot_targets()
            pb.stepSimulation(physicsClientId=c)
            self._read_joints()
        self._k = 0
        self._k_sensed = -1  # the first sample covers one step
        self._v_valid = False  # no acceleration estimate before the first step: a = 0
        self._post_step()
        self.sensors.gyro.reset(self._omega_imu())
        self.sensors.accel.reset(self._accel_true())
        if self.config.gui:
            pb.resetDebugVisualizerCamera(0.9, 45, -20, [0, 0, 0.2], physicsClientId=c)

    # ------------------------------------------------------------------ stepping

    def _init_servo_gains(self) -> None:
        """Split the joints between PyBullet motors and explicit PD (ServoConfig.mode) and cap
        the PD gains at the explicit-integration stability limit of each joint."""
        sc, c, rid = self.config.servo, self._cid, self.robot_id
        q = self._targets_all.tolist()
        M = np.array(pb.calculateMassMatrix(rid, q, physicsClientId=c))
        inertia = 1.0 / np.diag(np.linalg.inv(M))[6:]  # effective inertia, others free
        self.joint_effective_inertia_kgm2 = dict(zip(self._movable, inertia, strict=True))
        if sc.mode == "position":
            motor = set(self._movable)
        elif sc.mode == "pd":
            motor = set()
        else:
            motor = set(hoap3.LEG_WAIST_JOINTS)
        pos = [i for i, j in enumerate(self._movable) if j in motor]
        pdj = [i for i, j in enumerate(self._movable) if j not in motor]
        self._motor_pos, self._pd_pos = np.array(pos, dtype=int), np.array(pdj, dtype=int)
        self._motor_idx = [self._movable_idx[i] for i in pos]
        self._pd_idx = [self._movable_idx[i] for i in pdj]
        self._motor_forces = [self._forces[i] for i in pos]
        self._pd_force = self._force_arr[self._pd_pos]
        arm = [i for i in pdj if self._movable[i] in hoap3.ARM_JOINTS]
        self._pd_arm_pos = arm
        self._set_pd_caps(inertia, self._targets_all)
        self._tau = np.zeros(len(self._pd_pos))
        if self._pd_idx:  # switch off PyBullet's default velocity motors on the PD joints
            pb.setJointMotorControlArray(
                rid, self._pd_idx, pb.VELOCITY_CONTROL, forces=[0.0] * len(pdj), physicsClientId=c
            )

    def _set_pd_caps(self, inertia: np.ndarray, q_all: np.ndarray) -> None:
        """PD gains capped at the explicit-integration stability limits kp <= 0.5 I/dt^2,
        kd <= 0.5 I/dt for the effective inertias ``inertia`` (movable order) of posture
        ``q_all``; the arm posture they hold for is kept (see :meth:`_refresh_pd_caps`)."""
        sc, dt = self.config.servo, self.dt_s
        ip = inertia[self._pd_pos]
        self._kp = np.minimum(sc.kp_nm_per_rad, 0.5 * ip / dt**2)
        self._kd = np.minimum(sc.kd_nms_per_rad, 0.5 * ip / dt)
        self._kp_list, self._kd_list = self._kp.tolist(), self._kd.tolist()
        self._caps_arm_q = [float(q_all[i]) for i in self._pd_arm_pos]

    def _refresh_pd_caps(self) -> None:
        """Recompute the PD caps when an explicit-PD arm joint has moved more than
        PD_CAP_REFRESH_RAD since they were computed. The effective inertias change with the
        arm posture: an arm raised sideways leaves the shoulder pitch 7 % of its inertia at the
        default posture, and gains capped for that one chatter at the step rate (measured with
        the left arm at 75 deg: 500 Hz, +-900 deg/s at the shoulder, +-18 deg/s at the chest
        gyro). A still arm costs one comparison per joint and step."""
        q = self._state[: self._n_movable].tolist()
        for i, q0 in zip(self._pd_arm_pos, self._caps_arm_q, strict=True):
            if abs(q[i] - q0) > PD_CAP_REFRESH_RAD:
                break
        else:
            return
        M = np.array(pb.calculateMassMatrix(self.robot_id, q, physicsClientId=self._cid))
        self._set_pd_caps(1.0 / np.diag(np.linalg.inv(M))[6:], self._state[: self._n_movable])

    def _read_joints(self) -> None:
        js = pb.getJointStates(self.robot_id, self._movable_idx, physicsClientId=self._cid)
        self._state[: 2 * self._n_movable] = [s[0] for s in js] + [s[1] for s in js]

    def _apply_robot_targets(self) -> None:
        sc = self.config.servo
        if self._pd_idx:
            # tau = kp (q_t - q) - kd qd, saturated (_kernels.pd_torques)
            n, st, tau = self._n_movable, self._state, self._tau
            _k.pd_torques(
                st[:n],
                st[n : 2 * n],
                self._targets_all,
                self._pd_pos,
                self._kp,
                self._kd,
                self._pd_force,  # numpy: fault injection scales it in place
                tau,
            )
            pb.setJointMotorControlArray(
                self.robot_id,
                self._pd_idx,
                pb.TORQUE_CONTROL,
                forces=tau.tolist(),
                physicsClientId=self._cid,
            )
        if not self._targets_dirty or not self._motor_idx:
            return
        n = len(self._motor_idx)
        pb.setJointMotorControlArray(
            self.robot_id,
            self._motor_idx,
            pb.POSITION_CONTROL,
            targetPositions=self._targets_all[self._motor_pos].tolist(),
            targetVelocities=[0.0] * n,
            forces=self._motor_forces,
            positionGains=[sc.position_gain] * n,
            velocityGains=[sc.velocity_gain] * n,
            physicsClientId=self._cid,
        )
        self._targets_dirty = False

    def _drive_ramp(self, r: float, p: float, rd: float, pd: float) -> None:
        s = self.config.solver
        pb.setJointMotorControlArray(
            self.ramp_id,
            [0, 1],
            pb.POSITION_CONTROL,
            targetPositions=[r, p],
            targetVelocities=[rd, pd],
            forces=[s.ramp_max_torque_nm] * 2,
            positionGains=[s.ramp_position_gain] * 2,
            velocityGains=[s.ramp_velocity_gain] * 2,
            physicsClientId=self._cid,
        )

    def _ramp_block(self, b: int) -> list:
        t = (np.arange(_RAMP_BLOCK) + b * _RAMP_BLOCK) * self.dt_s
        return np.stack(self.ramp.evaluate(t), axis=1).tolist()

    def _ramp_target(self, k: int) -> tuple[float, float, float, float]:
        b = k // _RAMP_BLOCK
        if b != self._ramp_block_start:
            nxt = self._ramp_next
            self._ramp_table = nxt[1] if nxt is not None and nxt[0] == b else self._ramp_block(b)
            self._ramp_next = None
            self._ramp_block_start = b
        return tuple(self._ramp_table[k - b * _RAMP_BLOCK])  # type: ignore[return-value]

    def housekeeping(self) -> None:
        """Work no step needs at once, for a caller's idle time (the robot node's wait for its
        tick): the next block of ramp targets, and the check of the true CoM against
        PyBullet's link states when due (every TRUTH_CHECK_EVERY steps). Each costs tens of
        microseconds; done inside a step they would lengthen that cycle."""
        b = self._k // _RAMP_BLOCK + 1
        if self._ramp_next is None or self._ramp_next[0] != b:
            self._ramp_next = (b, self._ramp_block(b))
        if self._check_due:
            self._check_due = False
            d = float(np.abs(self._com_world() - self.com_world_m_pybullet()).max())
            self.truth_com_check_m = max(self.truth_com_check_m, d)

    @property
    def t_s(self) -> float:
        """Simulated time since cycle 0 (s)."""
        return self._k * self.dt_s

    @property
    def cycle(self) -> int:
        return self._k

    def set_joint_targets(self, q_rad: np.ndarray, over_steps: int = 1) -> None:
        """Position targets (21,) rad of the bus joints, Fujitsu ID order (hoap3.BUS_JOINTS).

        Applied from the next step() on; with ``over_steps`` = n > 1 the servos ramp linearly
        from their current targets and reach these after n steps (the servo loop runs at the
        physics rate while a bus cycle spans n steps: the classic profile's 2 ms). A target
        that jumps once per 2 ms instead shakes the body at 500 Hz, which a sensor sampled every
        bus cycle aliases into a constant (measured: the accelerometer tilt 2.7 deg off).
        Non-bus joints stay at 0. Raises ValueError on a wrong shape or non-finite values (the
        ServoBank filters bad commands before this).
        """
        q = np.asarray(q_rad, dtype=float)
        if q.shape != (hoap3.N_BUS,):
            raise ValueError(f"q_rad: expected shape ({hoap3.N_BUS},), got {q.shape}")
        if over_steps > 1:  # step() sets the points of the ramp
            if not np.isfinite(q).all():
                raise ValueError("q_rad: all values must be finite (rad)")
            start = self._targets_all[self._bus_pos_in_movable].copy()
            self._ramp_targets = [start, q - start, int(over_steps), 0]
        else:
            self._ramp_targets = None
            self._set_bus_targets(q)

    def _set_bus_targets(self, q: np.ndarray) -> None:
        changed = _k.set_targets(q, self._bus_pos_in_movable, self._targets_all)
        if changed < 0:
            raise ValueError("q_rad: all values must be finite (rad)")
        if changed:  # unchanged targets: no motor update needed
            self._targets_list = None
            self._targets_dirty = True

    def step(self) -> None:
        """Advance one dt_s: ramp drive to the profile at the new time, servos, physics."""
        rt = self._ramp_targets
        if rt is not None:  # set_joint_targets(..., over_steps): the next point of the ramp
            rt[3] += 1
            self._set_bus_targets(rt[0] + rt[1] * (rt[3] / rt[2]))
            if rt[3] >= rt[2]:
                self._ramp_targets = None
        self._apply_robot_targets()
        self._k += 1
        self._drive_ramp(*self._ramp_target(self._k))
        pb.stepSimulation(physicsClientId=self._cid)
        self._post_step()
        if self._pd_arm_pos:
            self._refresh_pd_caps()

    # ------------------------------------------------------------------ state

    def _post_step(self) -> None:
        """Read what every cycle needs, in three PyBullet calls (joint states, the CHEST and
        foot link states, the platform joints), and derive the IMU's true motion, the foot
        frames and the platform orientation in one compiled call (_kernels.derive_state)."""
        c, n, st, d = self._cid, self._n_movable, self._state, self._derived
        self._read_joints()
        # computeForwardKinematics: without it PyBullet returns the link frames from before the
        # last integration (measured: the whole-body CoM 0.33 mm behind the joint states on a
        # moving ramp); the velocities are current either way.
        ch, f0, f1 = pb.getLinkStates(
            self.robot_id,
            self._tracked_links,
            computeLinkVelocity=1,
            computeForwardKinematics=1,
            physicsClientId=c,
        )
        (r, rd, _, _), (p, pd, _, _) = pb.getJointStates(self.ramp_id, [0, 1], physicsClientId=c)
        base_p, base_q = pb.getBasePositionAndOrientation(self.robot_id, physicsClientId=c)
        st[2 * n : 2 * n + 30] = (
            ch[0] + ch[4] + ch[5] + ch[6] + ch[7] + f0[4] + f0[5] + f1[4] + f1[5]
        )
        st[2 * n + 30 : 2 * n + 34] = (r, p, rd, pd)
        st[2 * n + 34 :] = base_p + base_q
        cps = pb.getContactPoints(self.robot_id, self.ramp_id, physicsClientId=c)
        if cps:
            flat: list[float] = []
            add = flat.extend
            for cp in cps[:_MAX_CONTACTS]:  # the _kernels.CONTACT_WIDTH columns
                add((cp[3], *cp[5], cp[8], cp[9], *cp[7], cp[10], *cp[11], cp[12], *cp[13]))
            buf = self._contact_rows
            buf[: len(flat)] = flat
            rows = buf[: len(flat)].reshape(-1, _k.CONTACT_WIDTH)
        else:
            rows = self._no_contacts
        self._n_contacts = len(rows)
        self._v_prev[:] = d[_k.D_V : _k.D_V + 3]
        _k.derive_state(
            st,
            n,
            self._wp,
            rows,
            self._v_prev,
            self._v_valid,
            self._q_model,
            self._com_q_pos,
            self._com_model._mf,
            self._com_data.buf,
            self._R_base,
            self._points,
            d,
        )
        self._v_valid = True
        self._cache = {}
        if self._k % TRUTH_CHECK_EVERY == 0:
            self._check_due = True

    def _accel_true(self) -> np.ndarray:
        """Specific force (m/s^2) at the IMU point in the IMU frame (velocity differencing)."""
        return self._derived[_k.D_A : _k.D_A + 3]

    def _omega_imu(self) -> np.ndarray:
        """True angular velocity (rad/s) of the IMU, IMU frame."""
        return self._derived[_k.D_W : _k.D_W + 3]

    def _foot_frames(self) -> list[tuple[tuple, tuple]]:
        """R_FOOT, L_FOOT frames after the last step: (origin, row-major rotation) tuples."""
        if "feet" not in self._cache:
            d = self._derived[_k.D_FEET : _k.D_FEET + 24].tolist()
            self._cache["feet"] = [
                (tuple(d[0:3]), tuple(d[3:12])),
                (tuple(d[12:15]), tuple(d[15:24])),
            ]
        return self._cache["feet"]

    def _contacts(self) -> tuple[list[tuple[list, list]], bool, list[bool]]:
        """Per foot (contact points in the foot frame, forces along the sole normal N), whether
        a non-foot link touches the platform, and per foot whether a sole point is within
        FOOT_CONTACT_TOLERANCE_M of it (from _kernels.derive_state)."""
        if "ct" not in self._cache:
            feet: list[tuple[list, list]] = [([], []), ([], [])]
            for f, x, y, z, force in self._points[: self._n_contacts].tolist():
                if f >= 0:
                    feet[int(f)][0].append((x, y, z))
                    feet[int(f)][1].append(force)
            d = self._derived
            near = [bool(d[_k.D_NEAR]), bool(d[_k.D_NEAR + 1])]
            self._cache["ct"] = (feet, bool(d[_k.D_OTHER]), near)
        return self._cache["ct"]

    def _joint_states(self) -> tuple[np.ndarray, np.ndarray]:
        """Bus joint positions (rad) and velocities (rad/s) after the last step."""
        if "js" not in self._cache:
            b, n, st = self._bus_pos_in_movable, self._n_movable, self._state
            q, qd = st[:n][b], st[n : 2 * n][b]
            q.flags.writeable = qd.flags.writeable = False  # shared by sense() and truth()
            self._cache["js"] = (q, qd)
        return self._cache["js"]

    def _fsr_true(self) -> np.ndarray:
        """True forces (8,) N on the FSRs, from the platform contact forces (the kernel's split
        of FootForceSensors.distribute)."""
        return self._derived[_k.D_FSR : _k.D_FSR + 8]

    def bus_joint_positions_rad(self) -> np.ndarray:
        """True positions (21,) rad of the bus joints, Fujitsu ID order."""
        return self._joint_states()[0].copy()

    def sense(self) -> SensorReadings:
        """Sample every sensor model once. The models have state (filters, bias walk): they
        advance by the simulated time since the last sample (a bus cycle of 2 ms samples every
        second step; with dt_s there, the 10 Hz gyro filter would act as a 5 Hz one)."""
        q, _ = self._joint_states()
        dt = max(self._k - self._k_sensed, 1) * self.dt_s
        self._k_sensed = self._k
        return self.sensors.sample(
            self.t_s, q, self._omega_imu(), self._accel_true(), self._fsr_true(), dt
        )

    def ramp_state(self) -> tuple[float, float, float, float]:
        """Measured platform (roll, pitch, roll rate, pitch rate) rad, rad/s from PyBullet
        (read after the last step)."""
        o = 2 * self._n_movable + 30
        r, p, rd, pd = self._state[o : o + 4].tolist()  # (_kernels.state_size)
        return r, p, rd, pd

    def com_world_m(self) -> np.ndarray:
        """Whole-body CoM (world, m) after the last step (see GroundTruth.com_world_m)."""
        return self._com_world()

    def com_world_m_pybullet(self) -> np.ndarray:
        """Whole-body CoM (world, m) from PyBullet alone: sum m_i p_com_i / M over its base and
        link CoM positions (the reference World.truth is checked against)."""
        c, rid = self._cid, self.robot_id
        base = pb.getBasePositionAndOrientation(rid, physicsClientId=c)[0]
        ls = pb.getLinkStates(rid, self._all_links, computeForwardKinematics=1, physicsClientId=c)
        P = np.array([base, *(s[0] for s in ls)])
        return self._masses @ P / self.total_mass_kg

    def _com_world(self) -> np.ndarray:
        """CoM (world, m): the true model's SESC at the joint states, placed by the base pose
        (both read after the last step; _kernels.derive_state)."""
        return self._derived[_k.D_COM : _k.D_COM + 3].copy()

    def truth(self) -> GroundTruth:
        """Ground truth after the last step: a snapshot, derived fields computed on access."""
        q, qd = self._joint_states()
        n, st = self._n_movable, self._state.copy()
        model, q_pos = self._com_model, self._com_q_pos

        def waist() -> tuple[np.ndarray, np.ndarray]:  # from this step's base and joints
            data = model.create_data()
            sesc.forward_kinematics(model, data, st[:n][q_pos])
            R, p = sesc.frame_placement(model, data, "WAIST")
            base = st[2 * n + 34 :]
            R_base = _mat(base[3:]) @ self._base_inertial_R.T
            p_base = base[:3] - R_base @ self._base_inertial_pos
            return p_base + R_base @ p, R_base @ R

        return GroundTruth(
            self._truth_static,
            self.t_s,
            st,
            self._derived.copy(),
            self._points[: self._n_contacts].copy(),
            q,
            qd,
            waist,
        )

    def close(self) -> None:
        """Disconnect this world's physics client (idempotent)."""
        if self._cid >= 0:
            with contextlib.suppress(pb.error):
                pb.disconnect(physicsClientId=self._cid)
            self._cid = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()


def _quat_from_matrix(R: np.ndarray) -> list[float]:
    """Unit quaternion (x, y, z, w) of a rotation matrix."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        w, x, y, z = (
            0.25 * s,
            (R[2, 1] - R[1, 2]) / s,
            (R[0, 2] - R[2, 0]) / s,
            (R[1, 0] - R[0, 1]) / s,
        )
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        w, x, y, z = (
            (R[2, 1] - R[1, 2]) / s,
            0.25 * s,
            (R[0, 1] + R[1, 0]) / s,
            (R[0, 2] + R[2, 0]) / s,
        )
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        w, x, y, z = (
            (R[0, 2] - R[2, 0]) / s,
            (R[0, 1] + R[1, 0]) / s,
            0.25 * s,
            (R[1, 2] + R[2, 1]) / s,
        )
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        w, x, y, z = (
            (R[1, 0] - R[0, 1]) / s,
            (R[0, 2] + R[2, 0]) / s,
            (R[1, 2] + R[2, 1]) / s,
            0.25 * s,
        )
    return [x, y, z, w]
