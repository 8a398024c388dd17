"""The reader against Pinocchio on a corpus of real URDFs nobody here wrote.

example-robot-data (pinned wheel, fetched once and cached by sesc.corpus) and pybullet_data
(installed with pybullet). For every URDF that Pinocchio builds with a fixed base: ours loads
it, and the CoM and CoM Jacobian agree to 1e-9 m at seeded random configurations (continuous
joints are Pinocchio's (cos, sin)); the humanoids are also re-rooted at their feet and checked
against Pinocchio's frame placements and frame Jacobians. Deselect with `-m "not corpus"`.
"""

from __future__ import annotations

import contextlib
import io
import os
import warnings
import zlib
from pathlib import Path

import numpy as np
import pytest

import sesc
from sesc import corpus

pin = pytest.importorskip("pinocchio")
pytestmark = pytest.mark.corpus

TOL_M = 1e-9
N_CONFIGS = 3


@contextlib.contextmanager
def _quiet_fd2():
    """urdfdom prints its parse errors on the C stderr: keep them out of the test output."""
    saved = os.dup(2)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 2)
            yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


def _pin_build(path: Path):
    try:
        with _quiet_fd2():
            return pin.buildModelFromUrdf(str(path))
    except (RuntimeError, ValueError):
        return None


def _random_q(rng, model: sesc.Sesc) -> np.ndarray:
    prismatic = np.array([t == "prismatic" for t in model.joint_types], dtype=bool)
    span = np.where(prismatic, 0.5, np.pi)
    lo = np.where(np.isfinite(model.lower_rad), model.lower_rad, -span)
    hi = np.where(np.isfinite(model.upper_rad), model.upper_rad, span)
    return rng.uniform(lo, hi)


class PinReference:
    """Pinocchio's CoM and Jacobian of the whole robot in our joint order.

    Pinocchio gives the root link (and the links fixed to it) to the universe joint and leaves
    that inertia out of data.com; it is added back from model.inertias[0]."""

    def __init__(self, pm, model: sesc.Sesc):
        self.pm, self.pd = pm, pm.createData()
        ids = [pm.getJointId(name) for name in model.joint_names]
        assert all(i < pm.njoints for i in ids), "a joint of ours is not a Pinocchio joint"
        self.joints = [pm.joints[i] for i in ids]
        self.iv = [j.idx_v for j in self.joints]
        assert pm.nv == model.nq

    def q(self, q: np.ndarray) -> np.ndarray:
        pq = pin.neutral(self.pm)
        for jm, value in zip(self.joints, q, strict=True):
            if jm.nq == 2:  # continuous: (cos, sin)
                pq[jm.idx_q : jm.idx_q + 2] = np.cos(value), np.sin(value)
            else:
                pq[jm.idx_q] = value
        return pq

    def com_and_jacobian(self, pq: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        # eigenpy hands a 3 x 1 matrix back as a (3,) vector: reshape
        jac = np.reshape(pin.jacobianCenterOfMass(self.pm, self.pd, pq), (3, -1))[:, self.iv]
        m, c = float(self.pd.mass[0]), self.pd.com[0].copy()
        m0, c0 = self.pm.inertias[0].mass, self.pm.inertias[0].lever
        total = m + m0
        if total == 0.0:
            return np.full(3, np.nan), np.full_like(jac, np.nan)
        if m == 0.0:
            return c0.copy(), np.zeros_like(jac)
        return (m * c + m0 * c0) / total, jac * (m / total)

    def frame(self, pq: np.ndarray, link: str):
        """(R, p, J (6, n) linear then angular, world-aligned) of a link's body frame."""
        fid = self.pm.getFrameId(link, pin.BODY)
        pin.framesForwardKinematics(self.pm, self.pd, pq)
        placement = self.pd.oMf[fid]
        jac = pin.computeFrameJacobian(self.pm, self.pd, pq, fid, pin.LOCAL_WORLD_ALIGNED)
        jac = np.reshape(jac, (6, -1))[:, self.iv]
        return placement.rotation.copy(), placement.translation.copy(), jac


def _check_robot(path: Path, rel: str, pm, feet: tuple[str, ...]) -> tuple[int, int]:
    """Load with ours, compare with Pinocchio. Returns (number of warnings, re-rootings)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sesc.UrdfWarning)
        tree = sesc.KinematicTree.from_urdf(path)
    model = sesc.Sesc(tree)
    ref = PinReference(pm, model)
    assert model.total_mass == pytest.approx(
        pin.computeTotalMass(pm) + pm.inertias[0].mass, rel=1e-12, abs=1e-15
    ), rel
    rng = np.random.default_rng(zlib.crc32(rel.encode()))
    qs = np.array([_random_q(rng, model) for _ in range(N_CONFIGS)]).reshape(N_CONFIGS, -1)
    rerooted = [sesc.Sesc(tree.rerooted(foot)) for foot in feet]
    for q in qs:
        pq = ref.q(q)
        c_ref, j_ref = ref.com_and_jacobian(pq)
        if not np.isfinite(model.total_mass) or model.total_mass == 0.0:
            assert np.all(np.isnan(model.com(q))), rel
            continue
        c, jac = model.com_and_jacobian(q)
        np.testing.assert_allclose(c, c_ref, rtol=0, atol=TOL_M, err_msg=rel)
        np.testing.assert_allclose(jac, j_ref, rtol=0, atol=TOL_M, err_msg=rel)
        for foot, sub in zip(feet, rerooted, strict=True):
            # CoM in the foot frame: R^T (c - p); its Jacobian R^T (Jc - Jp + (c - p) x w)
            rot, pos, jf = ref.frame(pq, foot)
            d = c_ref - pos
            j_foot = rot.T @ (j_ref - jf[:3] + np.cross(d, jf[3:].T).T)
            c_foot, jac_foot = sub.com_and_jacobian(q)
            np.testing.assert_allclose(c_foot, rot.T @ d, rtol=0, atol=TOL_M, err_msg=foot)
            np.testing.assert_allclose(jac_foot, j_foot, rtol=0, atol=TOL_M, err_msg=foot)
            r_ours, p_ours = model.frame_placement(q, foot)
            np.testing.assert_allclose(p_ours, pos, rtol=0, atol=TOL_M, err_msg=foot)
            np.testing.assert_allclose(r_ours, rot, rtol=0, atol=1e-9, err_msg=foot)
    if model.total_mass > 0.0:  # the batch kernel on the same configurations
        com_b, jac_b = sesc.com_and_jacobian_batch(model, qs)
        for i, q in enumerate(qs):
            np.testing.assert_allclose(com_b[i], model.com(q), rtol=0, atol=1e-12, err_msg=rel)
            np.testing.assert_allclose(
                jac_b[i], model.com_jacobian(q), rtol=0, atol=1e-12, err_msg=rel
            )
    return len(tree.warnings), len(feet)


def _run_corpus(label: str, root: Path, feet: dict[str, tuple[str, ...]], capsys) -> dict:
    files = corpus.urdf_files(root)
    counts = {"files": len(files), "built": 0, "loaded": 0, "warned": 0, "rerooted": 0}
    refused: dict[str, str] = {}
    for path in files:
        rel = path.relative_to(root).as_posix()
        pm = _pin_build(path)
        if pm is None:  # Pinocchio only says "not a valid URDF"; urdfdom's reason went to fd 2
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", sesc.UrdfWarning)
                    sesc.KinematicTree.from_urdf(path)
                refused[rel] = "ours loads it"
            except sesc.UrdfError as exc:
                refused[rel] = f"ours too: {exc}"
            continue
        counts["built"] += 1
        n_warn, n_feet = _check_robot(path, rel, pm, feet.get(rel, ()))
        counts["loaded"] += 1
        counts["warned"] += n_warn > 0
        counts["rerooted"] += n_feet
    with capsys.disabled():
        print(
            f"\n[corpus] {label}: {counts['files']} URDFs, Pinocchio builds {counts['built']}, "
            f"ours loads {counts['loaded']} and agrees (CoM and Jacobian to {TOL_M:g} m at "
            f"{N_CONFIGS} configurations; {counts['rerooted']} foot re-rootings); "
            f"{counts['warned']} load with warnings; skipped {len(refused)} that Pinocchio "
            "refuses: " + "; ".join(f"{Path(k).name} ({v[:90]})" for k, v in refused.items())
        )
    return counts


def test_example_robot_data_corpus(capsys):
    try:
        root = corpus.example_robot_data()
    except corpus.CorpusUnavailable as exc:
        pytest.skip(f"example-robot-data {corpus.ERD_VERSION} cannot be fetched: {exc}")
    counts = _run_corpus(
        f"example-robot-data {corpus.ERD_VERSION}", root, corpus.HUMANOID_FEET, capsys
    )
    assert counts["files"] == 69 and counts["built"] == 68  # pinned wheel: ur3.urdf is empty
    assert counts["loaded"] == counts["built"]
    assert counts["rerooted"] == 2 * len(corpus.HUMANOID_FEET)


def test_pybullet_data_corpus(capsys):
    root = corpus.pybullet_data_dir()
    if root is None:
        pytest.skip("pybullet_data is not installed")
    feet = {"laikago/laikago_toes.urdf": ("toeFL", "toeRR")}
    counts = _run_corpus("pybullet_data", root, feet, capsys)
    assert counts["built"] >= 1000  # 1088 of 1095 with pybullet 3.2.7
    assert counts["loaded"] == counts["built"]


def test_cli_on_corpus_humanoids():
    """`hil sesc URDF` on each corpus humanoid: mass (Pinocchio's), r vectors, CoM, warnings."""
    from hil.cli import main

    try:
        root = corpus.example_robot_data()
    except corpus.CorpusUnavailable as exc:
        pytest.skip(f"example-robot-data {corpus.ERD_VERSION} cannot be fetched: {exc}")
    for rel, feet in corpus.HUMANOID_FEET.items():
        path = root / rel
        with _quiet_fd2():
            pm = pin.buildModelFromUrdf(str(path))
        mass = pin.computeTotalMass(pm) + pm.inertias[0].mass
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), warnings.catch_warnings():
            warnings.simplefilter("error")  # the CLI prints the warnings, it does not issue them
            assert main(["sesc", str(path), "--root", feet[0]]) == 0
        out = buf.getvalue()
        assert f"total mass: {mass:.4f} kg" in out, rel
        assert f"root {feet[0]}" in out
        assert "SESC vectors r" in out and "CoM at q = 0" in out
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", sesc.UrdfWarning)
            tree = sesc.KinematicTree.from_urdf_string(path.read_bytes())
        assert f"warnings: {len(tree.warnings) or 'none'}" in out
        for msg in tree.warnings:
            assert msg in out
