"""The picture of `hil identify`: the identified SESC against the URDF's (the paper's Fig. 10)
and the held-out prediction errors of both (PNG, matplotlib Agg)."""

from __future__ import annotations

import numpy as np

import sesc


def plot(
    identified: sesc.Sesc,
    urdf: sesc.Sesc,
    err_identified_mm: np.ndarray,
    err_urdf_mm: np.ndarray,
    path: str,
    summary: dict,
) -> None:
    """Left: both chains at the default posture (root R_FOOT, ramp frame axes, mm); right: the
    held-out CoM projection errors per posture."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    from robot_emu import hoap3

    names = list(urdf.joint_names)
    q = np.array([hoap3.DEFAULT_POSTURE_RAD.get(j, 0.0) for j in names])
    data = urdf.create_data()
    sesc.forward_kinematics(urdf, data, np.zeros(urdf.nq))
    R_foot_base, _ = sesc.frame_placement(urdf, data, "base_link")
    to_ramp = R_foot_base.T  # right sole frame -> ramp frame (z up at q = 0)
    sesc.forward_kinematics(urdf, data, q)
    origins = data.p @ to_ramp.T * 1e3
    fig = plt.figure(figsize=(12, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for k in range(1, urdf.nb):
        seg = origins[[int(urdf.parent[k]), k]]
        ax.plot(seg[:, 0], seg[:, 1], seg[:, 2], color="0.75", lw=1.2)
    for model, colour, label, lw in ((urdf, "tab:orange", "URDF SESC", 4.0),
                                     (identified, "purple", "identified SESC", 1.5)):  # fmt: skip
        chain = model.chain_points(q) @ to_ramp.T * 1e3
        ax.plot(*chain.T, color=colour, lw=lw, marker="o", ms=2.5, label=label)
        ax.scatter(*chain[-1], color=colour, s=50)
    pts = np.vstack([origins, identified.chain_points(q) @ to_ramp.T * 1e3])
    mid, half = (pts.max(0) + pts.min(0)) / 2, float(np.ptp(pts, 0).max()) / 2
    for setter, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid, strict=True):
        setter(m - half, m + half)
    ax.set_xlabel("x forward (mm)")
    ax.set_ylabel("y left (mm)")
    ax.set_zlabel("z up (mm)")
    ax.set_title("SESC at the default posture (root: right sole)")
    ax.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    x = np.arange(len(err_identified_mm))
    ax2.bar(x - 0.2, err_urdf_mm, 0.4, color="tab:orange", label="URDF SESC")
    ax2.bar(x + 0.2, err_identified_mm, 0.4, color="purple", label="identified SESC")
    ax2.set_xlabel("held-out posture")
    ax2.set_ylabel("CoM projection error (mm)")
    ax2.set_title(
        f"held out: identified RMS {summary['heldout_rms_mm']:.2f} mm, URDF "
        f"{summary['urdf_heldout_rms_mm']:.2f} mm\n{summary['n_train']} training postures, "
        f"rank {summary['rank']} ({summary.get('rank_used', summary['rank'])} used) of "
        f"{summary['n_unknowns']} unknowns"
    )
    ax2.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
