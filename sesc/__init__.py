"""SESC: Statically Equivalent Serial Chain kinematics (Cotton, Murray, Fraisse 2008).

Pure numpy + numba; no simulator, no bus. Build a tree from URDF, then the SESC model:

    tree = sesc.KinematicTree.from_urdf("robot.urdf", root="R_FOOT")
    model = sesc.Sesc(tree)
    data = model.create_data()
    c = sesc.com(model, data, q)               # (3,) view, root frame, metres
    J = sesc.com_jacobian(model, data, q)      # (3, n) view
"""

from sesc.algorithms import (
    com,
    com_and_jacobian_batch,
    com_jacobian,
    forward_kinematics,
    frame_jacobian,
    frame_placement,
)
from sesc.errors import IdentificationError, SescError, SescInputError, UrdfError, UrdfWarning
from sesc.identify import Identification, identify
from sesc.model import Data, Sesc
from sesc.plot import plot_chain, plot_workspace
from sesc.sescfile import fixed_joints_tree, load_identified, read_identified, write_identified
from sesc.tree import KinematicTree
from sesc.workspace import Workspace, com_workspace

__all__ = [
    "Data",
    "Identification",
    "IdentificationError",
    "KinematicTree",
    "Sesc",
    "SescError",
    "SescInputError",
    "UrdfError",
    "UrdfWarning",
    "Workspace",
    "com",
    "com_and_jacobian_batch",
    "com_jacobian",
    "com_workspace",
    "fixed_joints_tree",
    "forward_kinematics",
    "frame_jacobian",
    "frame_placement",
    "identify",
    "load_identified",
    "plot_chain",
    "plot_workspace",
    "read_identified",
    "write_identified",
]
