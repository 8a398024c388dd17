"""The configuration of an identification, the joints it varies and its SESC tree."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import canlink
import sesc
from hil.errors import UserError

#: Half-width (deg) of the random posture spans around the default posture, by joint kind.
SPANS_DEG = {  # keyed by the joint's child link (without the side)
    "LR": 12.0,  # hip yaw
    "LAA": 6.0,  # hip roll
    "LFE": 15.0,  # hip pitch
    "KN": 20.0,  # knee
    "AFE": 12.0,  # ankle pitch
    "AAA": 6.0,  # ankle roll
    "SFE": 60.0,  # shoulder pitch
    "SAA": 40.0,  # shoulder roll
    "SHR": 45.0,  # shoulder yaw
    "EB": 45.0,  # elbow
    "CHEST": 12.0,  # waist pitch
}
JOINT_GROUPS = ("all", "arms")
#: The CoP of the two halves of a measurement window may differ by this much (m) in a static
#: posture (a rocking body shows as a drift).
STATIC_DRIFT_M = 0.15e-3
#: In external mode a hold is given up when the measured tilt moves this much (rad).
TILT_DRIFT_RAD = math.radians(1.5)


@dataclass
class IdentifyConfig:
    """One identification. Durations in simulated s, angles in deg at this edge."""

    postures: int = 48
    seed: int = 0
    bus: str = canlink.DEFAULT_BUS_SPEC
    external: bool = False
    joints: str = "all"
    tilt_deg: float = 10.0
    heldout_fraction: float = 0.25
    #: "urdf": the solution is the minimum-norm correction of the URDF's SESC, singular
    #: directions below ``rcond`` (relative) dropped, so what the postures barely excite keeps
    #: the URDF's values; "none": eq. 15's plain pseudo-inverse from zero.
    prior: str = "urdf"
    rcond: float = 1e-4
    move_s: float = 1.0
    settle_s: float = 1.5
    measure_s: float = 0.6
    tilt_change_s: float = 2.5
    #: External only: the first K postures stand on level ground (accelerometer offset).
    level_postures: int | None = None
    world: dict = field(default_factory=dict)
    #: Strict lockstep (commands act in the cycle they answer); default: the pipelined timing
    #: of `hil run` (commands act one cycle later).
    strict_lockstep: bool = False
    lockstep_timeout_s: float = 1.0
    out: str = "sesc_identified.json"
    plot: str | None = None
    idle_timeout_s: float = 5.0
    #: Longest wait for the robot's first frame (it may still be starting).
    connect_timeout_s: float = 60.0


def free_joints(joints: str) -> tuple[str, ...]:
    """Bus joints the procedure moves (the others are held at the default posture)."""
    from robot_emu import hoap3

    if joints == "all":
        return tuple(hoap3.BUS_JOINTS)
    if joints == "arms":
        return tuple(hoap3.ARM_JOINTS)
    raise UserError(f"--joints {joints!r}: accepted are {', '.join(JOINT_GROUPS)}")


def identification_tree(free: tuple[str, ...]) -> tuple[sesc.KinematicTree, dict[str, float]]:
    """The URDF rooted at R_FOOT with every joint the robot holds still made fixed (the head,
    wrists and grippers at 0, bus joints not in ``free`` at the default posture)."""
    from robot_emu import HOAP3_URDF, hoap3

    tree = sesc.KinematicTree.from_urdf(HOAP3_URDF, root=hoap3.FOOT_LINKS[0])
    held = {j: float(hoap3.DEFAULT_POSTURE_RAD[j]) for j in tree.joint_names if j not in free}
    for j in hoap3.NON_BUS_JOINTS:
        held[j] = 0.0  # the world holds them at 0
    return sesc.fixed_joints_tree(tree, held), held
