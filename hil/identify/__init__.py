"""`hil identify`: the paper's identification (VI.B, eq. 13-15) run on the robot over the bus.

The procedure is a CAN controller node: it balances the robot with the SESC law of the URDF
(controller.core) while it drives the posture reference through N random postures within safe
spans of the default posture, each on one of several ramp tilts. Each posture is then held (the
command frozen) while the robot settles, and measured: the CoP of the 8 FSRs (for a static robot
the gravity projection of its CoM), the encoders, and the base orientation from the
accelerometer (its offset calibrated on the level postures). `sesc.identify` solves eq. 14-15
on the training postures; held-out postures are predicted with both the identified and the
URDF SESC.

Orchestrated (default): the robot is started here (`hil run`'s emulator process) on a ramp
profile written from the plan (csv: level first, then tilted groups), and the law balances with
the slope it commanded. ``external``: the robot is already on the bus; the law balances with the
Kalman slope estimate and the tilts come from whatever the ramp does.

Frames: the SESC is rooted at the right sole (R_FOOT); a posture's base rotation A0 maps that
frame to a gravity frame (z up); projections are [A0 p]_xy (m).

Modules: ``config`` (IdentifyConfig, the joints varied, the identification tree), ``plan``
(postures, tilt groups, schedule, ramp profile), ``measure`` (the bus node and its
measurements), ``geometry`` (FSR CoP, IMU frame, base rotation), ``solve`` (eq. 14 rows, gravity
per tilt group, sesc.identify, held-out errors), ``orchestrate`` (validation, the processes, the
files), ``plot`` (the PNG).
"""

from hil.identify.config import IdentifyConfig, free_joints, identification_tree
from hil.identify.geometry import Geometry
from hil.identify.measure import IdentifyNode, Measurement, ProcedureError
from hil.identify.orchestrate import partial_path, run, validate
from hil.identify.plan import Plan, make_plan, write_ramp_csv
from hil.identify.solve import (
    equations,
    gravity_directions,
    minimum_postures,
    n_heldout,
    solve,
)

__all__ = [
    "Geometry",
    "IdentifyConfig",
    "IdentifyNode",
    "Measurement",
    "Plan",
    "ProcedureError",
    "equations",
    "free_joints",
    "gravity_directions",
    "identification_tree",
    "make_plan",
    "minimum_postures",
    "n_heldout",
    "partial_path",
    "run",
    "solve",
    "validate",
    "write_ramp_csv",
]
