"""SESC core: paper example, random trees against an independent FK, Jacobians against finite
differences, re-rooting, batch, fast path against the numpy reference, Pinocchio."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import sesc
from sesc import reference
from sesc.urdfgen import random_tree, to_urdf

SEEDS = [11, 12, 13, 14, 15]


# ---------- independent homogeneous-transform FK on the generator's description ----------
def _tf(xyz, rpy):
    t = np.eye(4)
    t[:3, :3] = Rotation.from_euler("xyz", rpy).as_matrix()  # URDF: fixed axes x-y-z
    t[:3, 3] = xyz
    return t


def _motion(joint, q):
    t = np.eye(4)
    if joint["type"] in ("revolute", "continuous"):
        t[:3, :3] = Rotation.from_rotvec(np.asarray(joint["axis"]) * q).as_matrix()
    elif joint["type"] == "prismatic":
        t[:3, 3] = np.asarray(joint["axis"]) * q
    return t


def independent_link_transforms(spec, q):
    movable = [j for j in spec["joints"] if j["type"] != "fixed"]
    qmap = {j["name"]: q[i] for i, j in enumerate(movable)}
    by_child = {j["child"]: j for j in spec["joints"]}
    out = {}

    def world(name):
        if name not in out:
            if name not in by_child:
                out[name] = np.eye(4)
            else:
                j = by_child[name]
                out[name] = (
                    world(j["parent"])
                    @ _tf(j["xyz"], j["rpy"])
                    @ _motion(j, qmap.get(j["name"], 0.0))
                )
        return out[name]

    for link in spec["links"]:
        world(link["name"])
    return out


def independent_com(spec, q):
    tfs = independent_link_transforms(spec, q)
    num, total = np.zeros(3), 0.0
    for link in spec["links"]:
        t = tfs[link["name"]]
        num += link["mass"] * (t[:3, :3] @ link["com_xyz"] + t[:3, 3])
        total += link["mass"]
    return num / total


def random_q(rng, model, n=None):
    lo = np.where(np.isfinite(model.lower_rad), model.lower_rad, -np.pi)
    hi = np.where(np.isfinite(model.upper_rad), model.upper_rad, np.pi)
    shape = (model.nq,) if n is None else (n, model.nq)
    return rng.uniform(lo, hi, size=shape)


def random_rotation(rng, n=None):
    return Rotation.random(n, random_state=rng).as_matrix()


@pytest.fixture(params=SEEDS)
def tree_case(request):
    rng = np.random.default_rng(request.param)
    text, spec = random_tree(rng, n_links=int(rng.integers(6, 16)))
    tree = sesc.KinematicTree.from_urdf_string(text)
    return rng, text, spec, tree


# ---------- paper Fig. 1 / appendix example ----------
def test_paper_branched_example_r_vectors_and_com():
    rng = np.random.default_rng(1)
    m = [1.2, 0.7, 0.9, 0.4]
    c = [rng.uniform(-0.1, 0.1, 3) for _ in range(4)]
    d = [rng.uniform(-0.3, 0.3, 3) for _ in range(5)]  # d[1..4]: joint origins
    rpy = [rng.uniform(-1, 1, 3) for _ in range(5)]
    axes = [None, [0, 0, 1], [0, 1, 0], [1, 0, 0], [0, 1, 0]]
    links = [
        {
            "name": "base",
            "mass": 0.0,
            "com_xyz": np.zeros(3),
            "com_rpy": np.zeros(3),
            "inertia": np.zeros((3, 3)),
        }
    ]
    for i in range(4):
        links.append(
            {
                "name": f"L{i + 1}",
                "mass": m[i],
                "com_xyz": c[i],
                "com_rpy": np.zeros(3),
                "inertia": np.eye(3) * 1e-3,
            }
        )
    tree_edges = [("base", "L1"), ("L1", "L2"), ("L1", "L3"), ("L3", "L4")]  # Fig. 1
    joints = [
        {
            "name": f"j{i + 1}",
            "type": "revolute",
            "parent": p,
            "child": ch,
            "xyz": d[i + 1],
            "rpy": rpy[i + 1],
            "axis": np.array(axes[i + 1], float),
            "lower": -3.0,
            "upper": 3.0,
        }
        for i, (p, ch) in enumerate(tree_edges)
    ]
    model = sesc.Sesc(sesc.KinematicTree.from_urdf_string(to_urdf("fig1", links, joints)))
    big_m = sum(m)
    assert model.total_mass == pytest.approx(big_m, rel=1e-14)
    # eq. 5 for the tree: r_base = d1, r1 = (m1 c1 + m2 d2 + (m3 + m4) d3) / M, r2 = m2 c2 / M,
    # r3 = (m3 c3 + m4 d4) / M, r4 = m4 c4 / M
    expected = {
        "base": d[1],
        "L1": (m[0] * c[0] + m[1] * d[2] + (m[2] + m[3]) * d[3]) / big_m,
        "L2": m[1] * c[1] / big_m,
        "L3": (m[2] * c[2] + m[3] * d[4]) / big_m,
        "L4": m[3] * c[3] / big_m,
    }
    for k, name in enumerate(model.body_names):
        np.testing.assert_allclose(model.r[k], expected[name], atol=1e-15)
    # eq. 1 with T_i = origin(d_i, rpy_i) @ Rot(axis_i, q_i)
    for _ in range(5):
        q = rng.uniform(-3, 3, 4)
        t = [None] + [_tf(d[i], rpy[i]) @ _motion(joints[i - 1], q[i - 1]) for i in range(1, 5)]
        hom = [np.append(ci, 1.0) for ci in c]
        eq1 = (
            m[0] * t[1] @ hom[0]
            + m[1] * t[1] @ t[2] @ hom[1]
            + m[2] * t[1] @ t[3] @ hom[2]
            + m[3] * t[1] @ t[3] @ t[4] @ hom[3]
        )[:3] / big_m
        np.testing.assert_allclose(model.com(q), eq1, atol=1e-14)
        # eq. 7: the chain end is the CoM
        np.testing.assert_allclose(model.chain_points(q)[-1], eq1, atol=1e-14)


# ---------- random trees ----------
def test_com_matches_independent_fk(tree_case):
    rng, _, spec, tree = tree_case
    model = sesc.Sesc(tree)
    total = sum(link["mass"] for link in spec["links"])
    assert model.total_mass == pytest.approx(total, rel=1e-12)
    for _ in range(5):
        q = random_q(rng, model)
        np.testing.assert_allclose(model.com(q), independent_com(spec, q), atol=1e-12)


def test_frame_placement_matches_independent_fk(tree_case):
    rng, _, spec, tree = tree_case
    model = sesc.Sesc(tree)
    data = model.create_data()
    q = random_q(rng, model)
    tfs = independent_link_transforms(spec, q)
    sesc.forward_kinematics(model, data, q)
    for name in model.frame_names:
        rot, pos = sesc.frame_placement(model, data, name)
        np.testing.assert_allclose(rot, tfs[name][:3, :3], atol=1e-12)
        np.testing.assert_allclose(pos, tfs[name][:3, 3], atol=1e-12)


def _fd(f, q, eps=1e-6):
    cols = []
    for i in range(q.size):
        dq = np.zeros_like(q)
        dq[i] = eps
        cols.append((f(q + dq) - f(q - dq)) / (2 * eps))
    return np.stack(cols, axis=-1)


def test_com_jacobian_matches_finite_differences(tree_case):
    rng, _, spec, tree = tree_case
    model = sesc.Sesc(tree)
    for _ in range(3):
        q = random_q(rng, model)
        a0 = random_rotation(rng)
        np.testing.assert_allclose(
            model.com_jacobian(q), _fd(lambda x: independent_com(spec, x), q), atol=1e-8
        )
        np.testing.assert_allclose(
            model.com_jacobian(q, base_rotation=a0),
            _fd(lambda x, a0=a0: a0 @ independent_com(spec, x), q),
            atol=1e-8,
        )
        np.testing.assert_allclose(
            model.com(q, base_rotation=a0), a0 @ independent_com(spec, q), atol=1e-12
        )


def _log_so3(rot):
    return Rotation.from_matrix(rot).as_rotvec()


def test_frame_jacobian_matches_finite_differences(tree_case):
    rng, _, spec, tree = tree_case
    model = sesc.Sesc(tree)
    q = random_q(rng, model)
    for name in rng.choice(model.frame_names, size=4):
        jac = model.frame_jacobian(q, name)
        rot0, _ = model.frame_placement(q, name)
        lin = _fd(lambda x, n=name: independent_link_transforms(spec, x)[n][:3, 3], q)
        # angular velocity in the root frame: log(R(q+e) R(q-e)^T) / 2e
        ang = np.zeros((3, model.nq))
        eps = 1e-6
        for i in range(model.nq):
            dq = np.zeros(model.nq)
            dq[i] = eps
            rp = independent_link_transforms(spec, q + dq)[name][:3, :3]
            rm = independent_link_transforms(spec, q - dq)[name][:3, :3]
            ang[:, i] = _log_so3(rp @ rm.T) / (2 * eps)
        np.testing.assert_allclose(jac[:3], lin, atol=1e-8)
        np.testing.assert_allclose(jac[3:], ang, atol=1e-8)
        assert rot0.shape == (3, 3)


def test_rerooting_keeps_world_com_and_joint_signs(tree_case):
    rng, text, spec, tree = tree_case
    base = sesc.Sesc(tree)
    q = random_q(rng, base)
    world_com = base.com(q)
    frame_only = [lk["name"] for lk in spec["links"] if lk["mass"] == 0.0]
    roots = list(rng.choice(tree.link_names, size=3, replace=False)) + frame_only[:1]
    for root in roots:
        model = sesc.Sesc(sesc.KinematicTree.from_urdf_string(text, root=root))
        assert model.joint_names == base.joint_names
        assert model.root == root
        rot, pos = base.frame_placement(q, root)
        np.testing.assert_allclose(rot @ model.com(q) + pos, world_com, atol=1e-12)
        # Jacobian in the new root frame = R^T (J_com_world - J_rootframe_origin - w x (c - p))
        jw = base.com_jacobian(q)
        jf = base.frame_jacobian(q, root)
        expected = rot.T @ (jw - jf[:3] - np.cross(jf[3:].T, world_com - pos).T)
        np.testing.assert_allclose(model.com_jacobian(q), expected, atol=1e-10)
        assert model.total_mass == pytest.approx(base.total_mass, rel=1e-12)


def test_batch_equals_loop(tree_case):
    rng, _, _, tree = tree_case
    model = sesc.Sesc(tree)
    qs = random_q(rng, model, n=7)
    a0s = random_rotation(rng, 7)
    loop_c = np.array([model.com(q) for q in qs])
    loop_j = np.array([model.com_jacobian(q) for q in qs])
    np.testing.assert_allclose(model.com(qs), loop_c, atol=1e-15)
    np.testing.assert_allclose(model.com_jacobian(qs), loop_j, atol=1e-15)
    np.testing.assert_allclose(
        model.com(qs, base_rotation=a0s), np.einsum("nij,nj->ni", a0s, loop_c), atol=1e-14
    )
    np.testing.assert_allclose(
        model.com_jacobian(qs, base_rotation=a0s[0]), a0s[0] @ loop_j, atol=1e-14
    )
    c2, j2 = sesc.com_and_jacobian_batch(model, qs)
    np.testing.assert_allclose(c2, loop_c, atol=1e-15)
    np.testing.assert_allclose(j2, loop_j, atol=1e-15)
    out = (np.empty((7, 3)), np.empty((7, 3, model.nq)))
    c3, j3 = sesc.com_and_jacobian_batch(model, qs, out=out)
    assert c3 is out[0] and j3 is out[1]
    np.testing.assert_allclose(j3, loop_j, atol=1e-15)
    with pytest.raises(sesc.SescInputError, match="out: jac must be"):
        sesc.com_and_jacobian_batch(model, qs, out=(out[0], np.empty((7, 3, model.nq + 1))))


def test_fast_path_equals_numpy_reference(tree_case):
    rng, _, _, tree = tree_case
    model = sesc.Sesc(tree)
    data = model.create_data()
    for _ in range(3):
        q = random_q(rng, model)
        a0 = random_rotation(rng)
        rot, pos, r = reference.forward_kinematics(model, q)
        sesc.forward_kinematics(model, data, q)
        np.testing.assert_allclose(data.R, rot, atol=1e-12)
        np.testing.assert_allclose(data.p, pos, atol=1e-12)
        np.testing.assert_allclose(data.r, r, atol=1e-12)
        np.testing.assert_allclose(
            sesc.com(model, data, q, a0), reference.com(model, q, a0), atol=1e-12
        )
        np.testing.assert_allclose(
            sesc.com_jacobian(model, data, q), reference.com_jacobian(model, q), atol=1e-12
        )
        for name in model.frame_names[:5]:
            sesc.forward_kinematics(model, data, q)
            fr, fp = sesc.frame_placement(model, data, name)
            er, ep = reference.frame_placement(model, q, name)
            np.testing.assert_allclose(fr, er, atol=1e-12)
            np.testing.assert_allclose(fp, ep, atol=1e-12)
            np.testing.assert_allclose(
                sesc.frame_jacobian(model, data, name),
                reference.frame_jacobian(model, q, name),
                atol=1e-12,
            )


def test_chain_points_end_at_com_and_follow_r(tree_case):
    rng, _, _, tree = tree_case
    model = sesc.Sesc(tree)
    q = random_q(rng, model)
    pts = model.chain_points(q)
    assert pts.shape == (model.nb + 1, 3)
    np.testing.assert_allclose(pts[0], 0.0)
    np.testing.assert_allclose(pts[-1], model.com(q), atol=1e-14)
    rot, _, r = reference.forward_kinematics(model, q)
    np.testing.assert_allclose(np.diff(pts, axis=0), np.einsum("kij,kj->ki", rot, r), atol=1e-14)


def test_prismatic_r_depends_on_q():
    rng = np.random.default_rng(5)
    text, spec = random_tree(rng, n_links=6, types=("prismatic",), frame_only_fraction=0.0)
    model = sesc.Sesc(sesc.KinematicTree.from_urdf_string(text))
    data = model.create_data()
    q = random_q(rng, model)
    sesc.forward_kinematics(model, data, q)
    assert not np.allclose(data.r, model.r)
    np.testing.assert_allclose(model.com(q), independent_com(spec, q), atol=1e-12)


# ---------- hot path contract ----------
def test_single_config_results_are_views_and_out_copies():
    rng = np.random.default_rng(3)
    text, _ = random_tree(rng, n_links=8)
    model = sesc.Sesc(sesc.KinematicTree.from_urdf_string(text))
    data = model.create_data()
    q1, q2 = random_q(rng, model), random_q(rng, model)
    c1 = sesc.com(model, data, q1)
    kept = sesc.com(model, data, q1, out=np.empty(3))
    assert np.shares_memory(c1, data.buf)
    sesc.com(model, data, q2)
    np.testing.assert_allclose(c1, model.com(q2), atol=1e-15)  # the view was overwritten
    np.testing.assert_allclose(kept, model.com(q1), atol=1e-15)
    sesc.forward_kinematics(model, data, q1)
    ra, pa = sesc.frame_placement(model, data, model.frame_names[0])
    rb, pb = sesc.frame_placement(model, data, model.frame_names[1])
    assert not np.shares_memory(pa, pb)  # one slot per frame


def test_bad_inputs_raise_clear_value_errors():
    rng = np.random.default_rng(4)
    text, _ = random_tree(rng, n_links=6)
    model = sesc.Sesc(sesc.KinematicTree.from_urdf_string(text))
    data = model.create_data()
    n = model.nq
    with pytest.raises(sesc.SescInputError, match=r"q: expected shape"):
        sesc.com(model, data, np.zeros(n + 1))
    with pytest.raises(sesc.SescInputError, match=r"q: expected shape"):
        model.com(np.zeros((2, n + 1)))
    with pytest.raises(sesc.SescInputError, match="non-finite"):
        sesc.com_jacobian(model, data, np.full(n, np.nan))
    with pytest.raises(sesc.SescInputError, match="non-finite"):
        model.com(np.full((3, n), np.inf))
    with pytest.raises(sesc.SescInputError, match="not a rotation"):
        sesc.com(model, data, np.zeros(n), base_rotation=2 * np.eye(3))
    with pytest.raises(sesc.SescInputError, match="not a rotation"):
        sesc.com(model, data, np.zeros(n), base_rotation=-np.eye(3))
    with pytest.raises(sesc.SescInputError, match="base_rotation: expected shape"):
        sesc.com(model, data, np.zeros(n), base_rotation=np.eye(4))
    with pytest.raises(sesc.SescInputError, match="base_rotation: expected shape"):
        model.com(np.zeros((3, n)), base_rotation=np.stack([np.eye(3)] * 2))
    with pytest.raises(sesc.SescInputError, match="q: expected an array of numbers"):
        sesc.com(model, data, "abc")
    with pytest.raises(sesc.SescInputError, match="frame 'nope' is not a link"):
        model.frame_id("nope")
    with pytest.raises(sesc.SescInputError, match="out of range"):
        sesc.frame_jacobian(model, data, 999)
    with pytest.raises(sesc.SescInputError, match="data"):
        sesc.com(model, object(), np.zeros(n))
    other = sesc.Sesc(sesc.KinematicTree.from_urdf_string(random_tree(rng, n_links=9)[0]))
    with pytest.raises(sesc.SescInputError, match="data|q"):
        sesc.com(model, other.create_data(), np.zeros(n))
    # a list, an int array, a strided view and read-only arrays take the slow path
    frozen = np.zeros(n)
    frozen.flags.writeable = False
    np.testing.assert_allclose(sesc.com(model, data, frozen), model.com(np.zeros(n)))
    frozen_batch = np.zeros((3, n))
    frozen_batch.flags.writeable = False
    np.testing.assert_allclose(model.com_jacobian(frozen_batch)[1], model.com_jacobian(frozen))
    np.testing.assert_allclose(model.com(np.zeros((n, 2))[:, 0]), model.com(np.zeros(n)))
    np.testing.assert_allclose(sesc.com(model, data, [0.0] * n), model.com(np.zeros(n)))
    np.testing.assert_allclose(model.com(np.zeros(n, dtype=int)), model.com(np.zeros(n)))


# ---------- Pinocchio ----------
def test_against_pinocchio():
    pin = pytest.importorskip("pinocchio")
    rng = np.random.default_rng(21)
    text, spec = random_tree(
        rng, n_links=14, types=("revolute", "prismatic", "fixed"), frame_only_fraction=0.0
    )
    # Pinocchio gives the root link's inertia to the universe and leaves it out of the CoM
    for link in spec["links"]:
        if link["name"] == "link0":
            link["mass"], link["inertia"] = 0.0, np.zeros((3, 3))
    text = to_urdf("pin_check", spec["links"], spec["joints"])
    model = sesc.Sesc(sesc.KinematicTree.from_urdf_string(text))
    pm = pin.buildModelFromXML(text)
    pd = pm.createData()
    iq = [pm.joints[pm.getJointId(name)].idx_q for name in model.joint_names]
    iv = [pm.joints[pm.getJointId(name)].idx_v for name in model.joint_names]
    assert pm.nq == model.nq
    for _ in range(5):
        q = random_q(rng, model)
        pq = np.zeros(pm.nq)
        pq[iq] = q
        jp = pin.jacobianCenterOfMass(pm, pd, pq)
        np.testing.assert_allclose(model.com(q), pd.com[0], atol=1e-10)
        np.testing.assert_allclose(model.com_jacobian(q), jp[:, iv], atol=1e-10)
        assert model.total_mass == pytest.approx(pin.computeTotalMass(pm), rel=1e-12)


@pytest.mark.parametrize("zero_rpy", [False, True])  # and a fast path for X.R = I (rpy = 0)
@pytest.mark.parametrize("aligned", [False, True])  # the batch has an axis-aligned fast path
@pytest.mark.parametrize("scale", [1.0, 1e6])  # 1e6 rad takes the libm fallback
def test_batch_over_several_chunks_equals_reference(scale, aligned, zero_rpy):
    rng = np.random.default_rng(41)
    text, spec = random_tree(rng, n_links=16, aligned_axes=aligned)
    if zero_rpy:  # most real joints (31 of TALOS's 32) have rpy = 0
        for j in spec["joints"][::3]:
            j["rpy"] = np.zeros(3)
        for j in spec["joints"][1::3]:  # cos(1e-9) == 1.0 but X.R is not the identity
            j["rpy"] = np.array([1e-9, -1e-9, 1e-9])
        text = to_urdf("zero_rpy", spec["links"], spec["joints"])
    model = sesc.Sesc(sesc.KinematicTree.from_urdf_string(text))
    qs = random_q(rng, model, n=150) * scale  # 64-wide chunks: two full, one partial
    a0s = random_rotation(rng, 150)
    com_b, jac_b = sesc.com_and_jacobian_batch(model, qs, a0s)
    for i in (0, 63, 64, 127, 128, 149):
        np.testing.assert_allclose(com_b[i], reference.com(model, qs[i], a0s[i]), atol=1e-12)
        np.testing.assert_allclose(
            jac_b[i], reference.com_jacobian(model, qs[i], a0s[i]), atol=1e-12
        )
        np.testing.assert_allclose(model.com(qs[i]), reference.com(model, qs[i]), atol=1e-12)


def test_controller_sequence_reuses_one_update():
    """com_jacobian refreshes the placements, so frames can follow without forward_kinematics."""
    rng = np.random.default_rng(51)
    text, spec = random_tree(rng, n_links=10, aligned_axes=True)
    model = sesc.Sesc(sesc.KinematicTree.from_urdf_string(text))
    data = model.create_data()
    q = random_q(rng, model)
    a0 = random_rotation(rng)
    jac = sesc.com_jacobian(model, data, q, base_rotation=a0)
    np.testing.assert_allclose(jac, a0 @ reference.com_jacobian(model, q), atol=1e-12)
    np.testing.assert_allclose(data.com, independent_com(spec, q), atol=1e-12)
    tfs = independent_link_transforms(spec, q)
    for name in model.frame_names[-3:]:
        rot, pos = sesc.frame_placement(model, data, name)
        np.testing.assert_allclose(pos, tfs[name][:3, 3], atol=1e-12)
        np.testing.assert_allclose(
            sesc.frame_jacobian(model, data, name),
            reference.frame_jacobian(model, q, name),
            atol=1e-12,
        )
