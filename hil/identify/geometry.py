"""The geometry that turns raw measurements into eq. 14 rows: the URDF's SESC (right-sole root,
held joints fixed) and the FSR positions."""

from __future__ import annotations

import math

import numpy as np

import sesc
from sesc.spatial import axis_angle


class Geometry:
    """What turns raw measurements into eq. 14 rows: the SESC geometry (URDF, R_FOOT root,
    held joints fixed) and the FSR positions (docs/hoap3.md)."""

    def __init__(self, tree: sesc.KinematicTree) -> None:
        from robot_emu import hoap3
        from robot_emu.sensors import FsrConfig, fsr_positions_m

        self.model = sesc.Sesc(tree)  # URDF masses: the nominal prediction
        self.data = self.model.create_data()
        names = list(self.model.joint_names)
        self.q_idx = [(names.index(j), i) for i, j in enumerate(hoap3.BUS_JOINTS) if j in names]
        self.fsr_pos = (fsr_positions_m(FsrConfig(), "R"), fsr_positions_m(FsrConfig(), "L"))
        q0 = np.zeros(self.model.nq)
        sesc.forward_kinematics(self.model, self.data, q0)
        R_foot_base, _ = sesc.frame_placement(self.model, self.data, "base_link")
        self.R_ramp_foot = R_foot_base.T.copy()  # feet flat on the ramp, base upright at q = 0

    def q_model(self, q_bus: np.ndarray) -> np.ndarray:
        q = np.zeros(self.model.nq)
        for m, b in self.q_idx:
            q[m] = q_bus[b]
        return q

    def cop_root(self, q_bus: np.ndarray, fsr_n: np.ndarray) -> np.ndarray:
        """CoP (3,) of the 8 forces in the right sole frame (m); the left foot placed by the
        encoders."""
        sesc.forward_kinematics(self.model, self.data, self.q_model(q_bus))
        R_lf, p_lf = sesc.frame_placement(self.model, self.data, "L_FOOT")
        pts = np.vstack([self.fsr_pos[0], self.fsr_pos[1] @ R_lf.T + p_lf])
        f = np.asarray(fsr_n, dtype=float)
        return f @ pts / f.sum()

    def imu_rotation(self, q_bus: np.ndarray) -> np.ndarray:
        """R_root_imu (3, 3): the IMU (CHEST) frame in the root frame at the posture."""
        sesc.forward_kinematics(self.model, self.data, self.q_model(q_bus))
        return sesc.frame_placement(self.model, self.data, "CHEST")[0].copy()

    def base_rotation(self, up_root: np.ndarray) -> np.ndarray:
        """A0 (3, 3): root frame -> a gravity frame (z up) with the ramp frame's heading."""
        v = self.R_ramp_foot @ up_root
        axis = np.cross(v, [0.0, 0.0, 1.0])
        s, c = np.linalg.norm(axis), float(v[2])
        if s < 1e-12:
            return self.R_ramp_foot.copy()
        return axis_angle(axis / s, math.atan2(s, c)) @ self.R_ramp_foot
