"""The robot's shape on /robot (the URDF's geometry on the /tf frames), against PyBullet.

PyBullet loads the HOAP-3 URDF at a random posture; each of its collision shapes (type,
dimensions, world pose from PyBullet's own link states) must be where the 3D panel draws the
entity of that link: the /tf tree of SceneBuilder composed down to the link frame, then the
entity's primitive pose. Visual geometry, cylinders, materials and meshes (embedded) on a small
URDF; a mesh that cannot be read is a warning, not a failure; every message passes the
official foxglove.SceneUpdate schema. Each rolled-over file starts with the robot's shape.
"""

from __future__ import annotations

import base64
import math
import struct

import numpy as np
import pybullet as pb
import pytest
from test_logging_util import BASE_NS, check, write_synthetic

import canlink
from hil.analysis import open_log
from hil.recording import SCHEMAS
from hil.recording.robot_shape import quat_from_rpy, robot_entities
from hil.recording.scene import SceneBuilder, matrix_from_quat
from hil.recording.writer import rollover_path
from robot_emu import HOAP3_URDF
from robot_emu.hoap3 import DEFAULT_POSTURE_RAD


def _world_frames(tf: dict) -> dict[str, np.ndarray]:
    """Each frame's 4x4 pose in `world`, composing the FrameTransforms tree."""
    rel = {}
    for x in tf["transforms"]:
        T = np.eye(4)
        T[:3, :3] = matrix_from_quat([x["rotation"][k] for k in "xyzw"])
        T[:3, 3] = [x["translation"][k] for k in "xyz"]
        rel[x["child_frame_id"]] = (x["parent_frame_id"], T)
    out = {"world": np.eye(4)}

    def world(name: str) -> np.ndarray:
        if name not in out:
            parent, T = rel[name]
            out[name] = world(parent) @ T
        return out[name]

    for name in rel:
        world(name)
    return out


@pytest.fixture(scope="module")
def posed():
    """PyBullet's collision shapes in the world at a random posture, and SceneBuilder's /tf
    and /robot for the same posture."""
    rng = np.random.default_rng(7)
    c = canlink.load_contract(profile="fd")
    cid = pb.connect(pb.DIRECT)
    try:
        base_pos = [0.1, -0.05, 0.42]
        base_q = pb.getQuaternionFromEuler([0.1, -0.2, 0.3])
        rid = pb.loadURDF(HOAP3_URDF, base_pos, base_q, useFixedBase=True,
                          flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=cid)  # fmt: skip
        joints, links = {}, {"base_link": -1}
        for i in range(pb.getNumJoints(rid, physicsClientId=cid)):
            info = pb.getJointInfo(rid, i, physicsClientId=cid)
            joints[info[1].decode()] = i
            links[info[12].decode()] = i
        q_bus = rng.uniform(-0.5, 0.5, len(c.bus_joints))
        for name, v in [*DEFAULT_POSTURE_RAD.items(), *zip(c.bus_joints, q_bus, strict=True)]:
            if name in joints:
                pb.resetJointState(rid, joints[name], float(v), physicsClientId=cid)
        shapes = {}
        for name, li in links.items():
            if li < 0:  # base_link: no geometry in this URDF
                assert pb.getCollisionShapeData(rid, li, physicsClientId=cid) == ()
                continue
            # the link's inertial frame: where PyBullet gives its collision frames
            st = pb.getLinkState(rid, li, computeForwardKinematics=True, physicsClientId=cid)
            ref_p, ref_q = st[0], st[1]
            for sh in pb.getCollisionShapeData(rid, li, physicsClientId=cid):
                p, q = pb.multiplyTransforms(ref_p, ref_q, sh[5], sh[6])
                shapes.setdefault(name, []).append((sh[2], sh[3], np.array(p), q))
        waist = pb.getLinkState(rid, links["WAIST"], computeForwardKinematics=True,
                                physicsClientId=cid)  # fmt: skip
        truth = {"q_rad": q_bus, "base_pos_m": np.array(waist[4]), "base_quat_xyzw": waist[5],
                 "ramp_roll_rad": 0.0, "ramp_pitch_rad": 0.0,
                 "support_polygon_xy_m": np.zeros((0, 2)), "com_world_m": [0, 0, 0.3],
                 "com_proj_world_m": [0, 0, 0]}  # fmt: skip
    finally:
        pb.disconnect(cid)
    sb = SceneBuilder(HOAP3_URDF, list(c.bus_joints), dict(DEFAULT_POSTURE_RAD))
    tf, _ = sb.build(BASE_NS, truth)
    robot, warns = sb.robot(BASE_NS)
    return shapes, tf, robot, warns


def test_every_link_shape_is_where_pybullet_has_it(posed):
    shapes, tf, robot, warns = posed
    assert warns == []
    frames = _world_frames(tf)
    ents = {e["frame_id"]: e for e in robot["entities"]}
    assert set(ents) == set(shapes) and len(ents) == 15  # the 15 links with geometry
    kinds = {pb.GEOM_BOX: "cubes", pb.GEOM_SPHERE: "spheres"}
    for link, got in shapes.items():
        e = ents[link]
        assert e["frame_locked"] is True and e["lifetime"] == {"sec": 0, "nsec": 0}
        assert e["id"] == f"link/{link}" and link in frames  # on the link's own /tf frame
        for kind, dims, p_ref, q_ref in got:
            (prim,) = e[kinds[kind]]
            size = np.array([prim["size"][k] for k in "xyz"])
            assert size == pytest.approx(dims if kind == pb.GEOM_BOX else [2 * dims[0]] * 3)
            pose = prim["pose"]
            T = np.eye(4)
            T[:3, :3] = matrix_from_quat([pose["orientation"][k] for k in "xyzw"])
            T[:3, 3] = [pose["position"][k] for k in "xyz"]
            W = frames[link] @ T
            assert W[:3, 3] == pytest.approx(p_ref, abs=1e-3), link  # /tf rounds to 0.1 mm
            R_ref = matrix_from_quat(q_ref)
            assert np.abs(W[:3, :3] - R_ref).max() < 1e-3, link


def test_robot_message_passes_the_official_schema(posed):
    _, tf, robot, _ = posed
    check(robot, SCHEMAS["foxglove.SceneUpdate"])
    check(tf, SCHEMAS["foxglove.FrameTransforms"])
    kids = [x["child_frame_id"] for x in tf["transforms"]]
    assert len(kids) == len(set(kids))
    assert {"HEAD", "R_FOOT", "L_FOOT", "R_HAND", "base_link"} <= set(kids)  # fixed links


def _stl(path) -> bytes:
    """A binary STL of one triangle."""
    tri = struct.pack("<12fH", 0, 0, 1, 0, 0, 0, 0.1, 0, 0, 0, 0.1, 0, 0)
    data = b"\0" * 80 + struct.pack("<I", 1) + tri
    path.write_bytes(data)
    return data


def test_visuals_cylinders_materials_and_meshes(tmp_path):
    (tmp_path / "meshes").mkdir()
    mesh = _stl(tmp_path / "meshes" / "part.stl")
    (tmp_path / "robot.urdf").write_text(f"""<?xml version="1.0"?>
<robot name="t">
  <material name="blue"><color rgba="0 0 1 1"/></material>
  <link name="a">
    <visual><origin xyz="0 0 0.1" rpy="0 {math.pi / 2} 0"/>
      <geometry><cylinder radius="0.02" length="0.2"/></geometry><material name="blue"/></visual>
    <visual><geometry><mesh filename="package://t/meshes/part.stl" scale="2 2 2"/></geometry>
      <material name="red"><color rgba="1 0 0 0.5"/></material></visual>
    <collision><geometry><box size="1 1 1"/></geometry></collision>
  </link>
  <link name="b">
    <collision><geometry><mesh filename="meshes/missing.stl"/></geometry></collision>
    <collision><geometry><sphere radius="0.01"/></geometry></collision>
  </link>
  <link name="c"><collision><geometry><mesh filename="x.obj"/></geometry></collision></link>
  <joint name="j" type="fixed"><parent link="a"/><child link="b"/></joint>
  <joint name="k" type="fixed"><parent link="a"/><child link="c"/></joint>
</robot>""")
    stamp = {"sec": 1, "nsec": 2}
    ents, warns = robot_entities(tmp_path / "robot.urdf", stamp)
    check({"deletions": [], "entities": ents}, SCHEMAS["foxglove.SceneUpdate"])
    a, b = ents  # c has nothing that can be drawn
    assert a["frame_id"] == "a" and a["cubes"] == []  # visuals drawn, not the collision box
    (cyl,) = a["cylinders"]
    assert cyl["size"] == {"x": 0.04, "y": 0.04, "z": 0.2}
    assert cyl["color"] == {"r": 0.0, "g": 0.0, "b": 1.0, "a": 1.0}
    assert cyl["pose"]["position"] == {"x": 0.0, "y": 0.0, "z": 0.1}
    q = quat_from_rpy(0, math.pi / 2, 0)
    assert [cyl["pose"]["orientation"][k] for k in "xyzw"] == pytest.approx(q)
    assert matrix_from_quat(q) @ [0, 0, 1] == pytest.approx([1, 0, 0])  # axis z -> x
    (model,) = a["models"]
    assert model["media_type"] == "model/stl" and base64.b64decode(model["data"]) == mesh
    assert model["scale"] == {"x": 2.0, "y": 2.0, "z": 2.0} and model["color"]["a"] == 0.5
    assert b["frame_id"] == "b" and len(b["spheres"]) == 1 and b["models"] == []
    assert len(warns) == 2
    assert "link 'b' collision 0: mesh 'meshes/missing.stl': cannot read" in warns[0]
    assert "link 'c' collision 0: mesh 'x.obj': accepted are .stl, .dae, .glb" in warns[1]


def test_each_rolled_over_file_starts_with_the_robot_shape(tmp_path):
    path = tmp_path / "r.mcap"
    write_synthetic(path, cycles=250, rollover_s=0.1)
    parts = [rollover_path(path, i) for i in range(3)]
    shapes = []
    for p in parts:
        r = open_log(p)
        t0 = min(t for _, t, _ in r.decoded(["/truth"]))
        got = list(r.decoded(["/robot"]))
        assert len(got) == 1 and got[0][1] == t0, p  # at the file's first cycle
        shapes.append(got[0][2]["entities"])
    assert shapes[0] == shapes[1] == shapes[2] and len(shapes[0]) == 15
