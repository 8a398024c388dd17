"""URDF parsing: fixed-link merging, attributes, and every malformed-URDF error."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import sesc

INERTIAL = (
    '<inertial><origin xyz="{x} 0 0"/><mass value="{m}"/>'
    '<inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
)


def _robot(links: str, joints: str) -> str:
    return f'<robot name="t">{links}{joints}</robot>'


def _link(name: str, m: float = 1.0, x: float = 0.0) -> str:
    return f'<link name="{name}">{INERTIAL.format(m=m, x=x)}</link>'


def _joint(name, parent, child, jtype="revolute", extra='<axis xyz="0 0 1"/>', xyz="0.1 0 0"):
    return (
        f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
        f'<origin xyz="{xyz}"/>{extra}</joint>'
    )


GOOD_LINKS = _link("a") + _link("b") + _link("c") + '<link name="tip"/>'
GOOD_JOINTS = (
    _joint("j1", "a", "b", extra='<axis xyz="0 0 2"/><limit lower="-1" upper="0.5"/>')
    + _joint("jf", "b", "c", "fixed", "")
    + _joint("j2", "c", "tip", "continuous")
)


def test_attributes_and_fixed_merge():
    tree = sesc.KinematicTree.from_urdf_string(_robot(GOOD_LINKS, GOOD_JOINTS))
    assert tree.root == "a"
    assert tree.joint_names == ("j1", "j2")
    assert tree.joint_types == ("revolute", "continuous")
    np.testing.assert_array_equal(tree.lower_rad, [-1.0, -np.inf])
    np.testing.assert_array_equal(tree.upper_rad, [0.5, np.inf])
    assert tree.link_names == ("a", "b", "c", "tip")
    model = sesc.Sesc(tree)
    assert model.nb == 3  # a | b + c (fixed) | tip
    # body b+c: masses 1 + 1, CoMs at x = 0 (b) and x = 0.1 (c, through the fixed joint)
    np.testing.assert_allclose(model.body_mass, [1.0, 2.0, 0.0])
    np.testing.assert_allclose(model.body_com[1], [0.05, 0.0, 0.0])
    # inertia about the merged CoM: 2 * 0.01 I + parallel-axis 2 * 0.05^2 on y and z
    np.testing.assert_allclose(np.diag(model.body_inertia[1]), [0.02, 0.025, 0.025])
    assert model.frame_id("c") != model.frame_id("b")
    rot, pos = model.frame_placement(np.array([0.0, 0.0]), "tip")
    np.testing.assert_allclose(pos, [0.3, 0.0, 0.0])  # three 0.1 m origins


def test_missing_mesh_and_file(tmp_path):
    text = _robot(
        '<link name="a"><visual><geometry><mesh filename="nowhere/x.stl"/></geometry></visual>'
        + INERTIAL.format(m=1, x=0)
        + "</link>"
        + _link("b"),
        _joint("j", "a", "b"),
    )
    path = tmp_path / "r.urdf"
    path.write_text(text)
    assert sesc.KinematicTree.from_urdf(path).joint_names == ("j",)
    with pytest.raises(sesc.UrdfError, match="cannot read URDF file"):
        sesc.KinematicTree.from_urdf(tmp_path / "absent.urdf")


@pytest.mark.parametrize(
    ("text", "pattern"),
    [
        ("<robot><link name='a'>", "unparsable URDF XML"),
        ("<rabbit/>", r"root element is <rabbit>"),
        ("<robot name='x'/>", "no <link>"),
        (
            _robot(GOOD_LINKS, _joint("j1", "a", "b", "floating")),
            r"joint 'j1': unsupported URDF type 'floating'",
        ),
        (
            _robot(GOOD_LINKS, _joint("j1", "a", "b", "spherical")),
            r"joint 'j1': unknown type 'spherical' \(accepted: revolute, continuous, prismatic",
        ),
        (_robot(GOOD_LINKS, _joint("j1", "a", "zz")), r"joint 'j1': child link 'zz' is not"),
        (_robot(GOOD_LINKS, _joint("j1", "qq", "b")), r"joint 'j1': parent link 'qq' is not"),
        (_robot(GOOD_LINKS, _joint("j1", "a", "a")), r"joint 'j1': parent and child .* cycle"),
        (
            _robot(
                GOOD_LINKS, _joint("j1", "a", "b") + _joint("j2", "b", "c") + _joint("j3", "c", "b")
            ),
            r"joint 'j3': link 'b' is already the child of joint 'j1'",
        ),
        (
            _robot(GOOD_LINKS, _joint("j1", "b", "c") + _joint("j2", "c", "b")),
            r"joint 'j\d': the joints form a cycle through link '[bc]'",
        ),
        (_robot(GOOD_LINKS, _joint("j1", "a", "b")), r"URDF has 3 root links \(a, c, tip\)"),
        (
            _robot(_link("a", m=-1.0) + _link("b"), _joint("j", "a", "b")),
            r"link 'a': <mass value> must be finite and >= 0",
        ),
        (
            _robot(
                '<link name="a"><inertial><mass value="1"/><inertia ixx="x" iyy="1" izz="1"/>'
                "</inertial></link>" + _link("b"),
                _joint("j", "a", "b"),
            ),
            r"link 'a' <inertia>: ixx='x' is not a number",
        ),
        (
            _robot(
                '<link name="a"><inertial><mass value="1"/><inertia ixx="inf" iyy="1" izz="1"/>'
                "</inertial></link>" + _link("b"),
                _joint("j", "a", "b"),
            ),
            r"link 'a': <inertia> has non-finite entries",
        ),
        (
            _robot(_link("a", m=float("inf")) + _link("b"), _joint("j", "a", "b")),
            r"link 'a': <mass value> must be finite and >= 0, got inf",
        ),
        (_robot(_link("a") + _link("a"), ""), r"link 'a' is defined twice"),
        (
            _robot(GOOD_LINKS, _joint("j", "a", "b") + _joint("j", "b", "c")),
            r"joint 'j' is defined twice",
        ),
        (
            _robot(GOOD_LINKS, _joint("j", "a", "b", extra='<axis xyz="0 0 0"/>')),
            r"joint 'j': <axis xyz> must be a non-zero vector",
        ),
        (
            _robot(GOOD_LINKS, _joint("j", "a", "b", xyz="1 2")),
            r"joint 'j' <origin xyz>: '1 2' is not 3",
        ),
        (_robot("<link/>", ""), r"a <link> has no name"),
        (_robot(GOOD_LINKS, '<joint type="fixed"/>'), r"a <joint> has no name"),
        (
            _robot(GOOD_LINKS, '<joint name="j" type="fixed"><child link="b"/></joint>'),
            r"joint 'j': missing <parent link=...>",
        ),
    ],
)
def test_malformed_urdf_raises_one_line_error_naming_element(text, pattern):
    with pytest.raises(sesc.UrdfError, match=pattern) as info, warnings.catch_warnings():
        warnings.simplefilter("error")  # and no warning first
        sesc.KinematicTree.from_urdf_string(text)
    assert "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)


def test_bad_root():
    text = _robot(GOOD_LINKS, GOOD_JOINTS)
    with pytest.raises(sesc.UrdfError, match=r"root 'nope' is not a link of the URDF"):
        sesc.KinematicTree.from_urdf_string(text, root="nope")
    tree = sesc.KinematicTree.from_urdf_string(text, root="tip")  # frame-only link
    assert tree.root == "tip"
    assert tree.rerooted("c").root == "c"


# ---------- oddities: warnings, not errors (fixtures from real URDFs of the corpus) ----------
def _inertial(m, ixx=0, iyy=0, izz=0, ixy=0, ixz=0, iyz=0, xyz="0 0 0"):
    return (
        f'<inertial><origin xyz="{xyz}"/><mass value="{m}"/><inertia ixx="{ixx}" iyy="{iyy}" '
        f'izz="{izz}" ixy="{ixy}" ixz="{ixz}" iyz="{iyz}"/></inertial>'
    )


def _two_links(odd_inertial: str, limit: str = "") -> str:
    return _robot(
        _link("base") + f'<link name="odd">{odd_inertial}</link>',
        _joint("j", "base", "odd", extra=f'<axis xyz="0 0 1"/>{limit}'),
    )


ODDITIES = {
    # TALOS rgbd_optical_frame, Baxter grippers: a mass with an all-zero <inertia>
    "point mass": (_two_links(_inertial(0.01, xyz="0.2 0 0")), r"link 'odd': .*point mass"),
    # iCub head: ixz = 2.40741e-35, the rest 0 (eigenvalues -2.4e-35, 0, 2.4e-35)
    "round-off point mass": (
        _two_links(_inertial(1.33687, ixz=2.40741e-35, xyz="0.0185 -0.1108 6.78454e-18")),
        r"link 'odd': <inertia> is zero for a 1.33687 kg mass",
    ),
    # ANYmal, HyQ, Go1, B1 base: every entry 1e-6 (eigenvalues -2.5e-22, 3.4e-23, 3e-06)
    "round-off rank one": (
        _two_links(_inertial(1e-6, *([1e-6] * 6))),
        r"link 'odd': <inertia> eigenvalues .* break the triangle inequality",
    ),
    # Romeo body: physically impossible (eigenvalue -0.0213)
    "impossible inertia": (
        _two_links(
            _inertial(
                5.11337, 0.0564204, 0.0521042, 0.021185, 7.26322e-05, -0.0575115, -3.39086e-05
            )
        ),
        r"link 'odd': <inertia> is not positive semi-definite \(eigenvalues -0.0213, ",
    ),
    # pybullet_data cartpole.urdf: lower="1" upper="-1", PyBullet's idiom for no limit
    "inverted limit": (
        _two_links(_inertial(1.0, 0.01, 0.01, 0.01), '<limit lower="1" upper="-1"/>'),
        r"joint 'j': <limit> lower 1 > upper -1; treated as no limit",
    ),
    # pybullet_data plane.urdf & co.: nothing has mass
    "massless robot": (
        _robot('<link name="base"/><link name="odd"/>', _joint("j", "base", "odd")),
        r"robot 't': total mass is 0 kg, so the CoM and its Jacobian are NaN",
    ),
    # an XML declaration after a blank first line (tinyxml2, hence Pinocchio, reads it)
    "declaration after a blank line": (
        "\n" + '<?xml version="1.0"?>\n' + _two_links(_inertial(1.0, 0.01, 0.01, 0.01)),
        r"the XML declaration <\?xml \.\.\.\?> is not at the very start",
    ),
}


@pytest.mark.parametrize("kind", list(ODDITIES))
def test_oddity_is_a_warning_not_an_error(kind):
    text, pattern = ODDITIES[kind]
    with pytest.warns(sesc.UrdfWarning, match=pattern) as record:
        tree = sesc.KinematicTree.from_urdf_string(text)
    assert len(record) == 1  # said once
    assert len(tree.warnings) == 1 and "\n" not in tree.warnings[0]
    assert str(record[0].message) == tree.warnings[0]
    assert record[0].filename == __file__  # points at the caller, not into sesc
    model = sesc.Sesc(tree)
    assert model.warnings == tree.warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        rerooted = tree.rerooted("odd")  # kept, not issued again
    assert rerooted.warnings == tree.warnings
    # the model is still right: the CoM from the masses and CoM positions alone
    links = {n: tree.links[n] for n in ("base", "odd")}
    q = np.array([0.7])
    _, p_odd = model.frame_placement(q, "odd")
    r_odd, _ = model.frame_placement(q, "odd")
    total = links["base"].mass_kg + links["odd"].mass_kg
    if total == 0.0:
        assert np.all(np.isnan(model.com(q))) and np.all(np.isnan(model.com_jacobian(q)))
        np.testing.assert_allclose(p_odd, [0.1, 0.0, 0.0])  # frames still work
        return
    expected = (
        links["base"].mass_kg * links["base"].com_m
        + links["odd"].mass_kg * (r_odd @ links["odd"].com_m + p_odd)
    ) / total
    np.testing.assert_allclose(model.com(q), expected, atol=1e-15)


def test_inverted_limit_means_no_limit():
    text, _ = ODDITIES["inverted limit"]
    with pytest.warns(sesc.UrdfWarning):
        tree = sesc.KinematicTree.from_urdf_string(text)
    np.testing.assert_array_equal(tree.lower_rad, [-np.inf])
    np.testing.assert_array_equal(tree.upper_rad, [np.inf])


def test_sound_inertias_do_not_warn():
    rod = _inertial(2.0, 0.0, 0.5, 0.5)  # a thin rod along x: eigenvalues 0, I, I
    frame_only = '<inertial><mass value="0"/><inertia ixx="0" iyy="0" izz="0"/></inertial>'
    # iCub r_upper_leg style round-off on a physical inertia: -1e-22 next to 1e-2
    noisy = _inertial(1.0, 0.01, 0.01, 1e-22, ixz=1e-22)
    for odd in (rod, frame_only, noisy):
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            tree = sesc.KinematicTree.from_urdf_string(_two_links(odd))
        assert tree.warnings == ()


def test_bytes_in_their_declared_encoding(tmp_path):
    text = '<?xml version="1.0" encoding="ISO-8859-1"?>' + _two_links(_inertial(1.0, 1, 1, 1))
    text = text.replace('name="odd"', 'name="\u00e9paule"').replace('"odd"', '"\u00e9paule"')
    path = tmp_path / "latin1.urdf"
    path.write_bytes(text.encode("latin-1"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tree = sesc.KinematicTree.from_urdf(path)
    assert "\u00e9paule" in tree.link_names


def test_hil_sesc_prints_the_warnings(tmp_path, capsys):
    from hil.cli import main

    text, _ = ODDITIES["impossible inertia"]
    path = tmp_path / "romeo_like.urdf"
    path.write_text(text)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # printed with the output, not issued
        assert main(["sesc", str(path), "--plot", str(tmp_path / "c.png")]) == 0
    out = capsys.readouterr().out
    assert "warnings: 1\n  link 'odd': <inertia> is not positive semi-definite" in out
    assert (tmp_path / "c.png").read_bytes()[:4] == b"\x89PNG"
    massless = tmp_path / "plane.urdf"
    massless.write_text(ODDITIES["massless robot"][0])
    assert main(["sesc", str(massless)]) == 0
    assert "total mass is 0 kg" in capsys.readouterr().out
    assert main(["sesc", str(massless), "--plot", str(tmp_path / "p.png")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "has no mass, so it has no SESC to draw" in err


def test_hil_sesc_error_names_the_file(tmp_path, capsys):
    from hil.cli import main

    path = tmp_path / "ur3.urdf"  # example-robot-data's ur3.urdf: a <robot> with no <link>
    path.write_text('<?xml version="1.0"?><robot name="ur3"/>')
    assert main(["sesc", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert f"URDF '{path}': URDF <robot> has no <link>" in err
