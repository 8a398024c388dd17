"""Shared helpers of the logging tests (synthetic records through the real recorder code) and
the schema validator used when jsonschema is not installed."""

from __future__ import annotations

import numpy as np

import canlink
from hil.recording.encode import Encoder
from hil.recording.recorder import attachments, run_metadata
from hil.recording.scene import SceneBuilder
from hil.recording.writer import LogWriter

BASE_NS = 1_800_000_000_000_000_000


def write_synthetic(path, cycles: int = 300, seed: int = 0, fell_at: int | None = None,
                    **writer_kw) -> dict:  # fmt: skip
    """A log of `cycles` cycles made by the recorder's own Encoder from real canlink frames
    and plausible truth / controller records. Returns what was fed in (for assertions)."""
    from robot_emu import HOAP3_URDF
    from robot_emu.hoap3 import DEFAULT_POSTURE_RAD

    rng = np.random.default_rng(seed)
    c = canlink.load_contract(profile="fd")
    rtx, ctx = c.robot_tx(), c.controller_tx()
    w = LogWriter(path, attachments=attachments("fd", HOAP3_URDF, {"controller": "sesc-kf"}),
                  metadata=run_metadata("test", {"profile": "fd"}, seed), **writer_kw)  # fmt: skip
    scene = SceneBuilder(HOAP3_URDF, list(c.bus_joints), dict(DEFAULT_POSTURE_RAD))
    enc = Encoder(w, c, base_ns=BASE_NS, scene=scene, scene_every=30)
    nj = len(c.bus_joints)
    fed = {"sensors": [], "commands": [], "truth": [], "ctrl": []}
    poly = np.array([[0.05, -0.1], [0.05, 0.1], [-0.05, 0.1], [-0.05, -0.1]])
    wall = BASE_NS
    for k in range(cycles):
        t = k * 1e-3
        q = rng.integers(-3000, 3000, nj)
        pkt = canlink.SensorPacket(k, q, rng.integers(-50, 50, 3), rng.integers(-80, 80, 3),
                                   rng.integers(0, 2000, 8))  # fmt: skip
        fed["sensors"].append(pkt)
        msgs = rtx.sync(k) + rtx.sensors(pkt)
        if k % 10 == 0:
            msgs += rtx.status(canlink.StatusPacket(k, 0, False, False, False, 0, 0, 0, 0))
        for i, m in enumerate(msgs):
            enc.handle(("F", wall + k * 10**6 + i * 10**4, m.arbitration_id, bytes(m.data),
                        True, True, 0))  # fmt: skip
        cmd = canlink.CommandPacket(k, q // 2)
        fed["commands"].append(cmd)
        for i, m in enumerate(ctx.command(cmd) + ctx.heartbeat(
                canlink.HeartbeatPacket(k, 1, 0, 400 + k % 7))):  # fmt: skip
            enc.handle(("F", wall + k * 10**6 + 5 * 10**5 + i * 10**4, m.arbitration_id,
                        bytes(m.data), True, True, 1))  # fmt: skip
        roll, pitch = 0.1 * np.sin(t), -0.05 * t
        com = np.array([0.01 * np.sin(3 * t), 0.02, 0.3])
        fell = fell_at is not None and k >= fell_at
        cont = None
        if k % 10 == 0:
            cont = (poly + 0.001 * k, 0.04 - 1e-5 * k, poly + 0.001 * k, (True, True), fell,
                    "trunk tilt > 45 deg" if fell else "", np.array([0.0, 0.0, 0.35]),
                    np.array([0.0, 0.0, 0.0, 1.0]), q / 11975.0)  # fmt: skip
        feet = np.array([[0.0, -0.05, 0.0], [1e-5 * k, 0.05, 0.0]])
        # the robot's work and command latency of cycle k - 1 (s), as hil/recording/tap.py
        timing = (float("nan"),) * 2 if k == 0 else ((400 + k % 13) * 1e-6, (600 + k % 17) * 1e-6)
        truth = ("E", k, wall + k * 10**6, t, roll, pitch, 0.1, -0.05, com, feet, cont, True,
                 False, k // 100, 0, 0, 0, 0, 0, 0, timing)  # fmt: skip
        fed["truth"].append(truth)
        enc.handle(truth)
        est = (roll + 0.001, pitch - 0.002, 0.1, -0.05, 1e-3, 1e-3, np.zeros(3), True, False,
               False, np.arange(7.0), np.eye(7).ravel())  # fmt: skip
        ctrl = ("C", k, wall + k * 10**6 + 4 * 10**5, 300.0 + (k % 50), 1, 0, roll + 0.001,
                pitch - 0.002, (0.0, 0.0), (com[0], com[1]), None, 0, 0, est)  # fmt: skip
        fed["ctrl"].append(ctrl)
        enc.handle(ctrl)
    enc.finish()
    w.close()
    fed["writer"] = w
    return fed


def validate(instance, schema: dict, path: str = "$") -> None:
    """Minimal JSON-schema check (type, properties, required, items, min/maxItems, enum),
    the subset our schemas use; jsonschema is used instead when installed."""
    t = schema.get("type")
    if t is not None:
        types = t if isinstance(t, list) else [t]
        ok = {
            "object": isinstance(instance, dict),
            "array": isinstance(instance, list),
            "string": isinstance(instance, str),
            "boolean": isinstance(instance, bool),
            "integer": isinstance(instance, int) and not isinstance(instance, bool),
            "number": isinstance(instance, int | float) and not isinstance(instance, bool),
            "null": instance is None,
        }
        assert any(ok[x] for x in types), f"{path}: {instance!r} is not {types}"
    if "enum" in schema:
        assert instance in schema["enum"], f"{path}: {instance!r} not in {schema['enum']}"
    if isinstance(instance, dict):
        for k in schema.get("required", []):
            assert k in instance, f"{path}: missing {k!r}"
        props = schema.get("properties", {})
        for k, v in instance.items():
            if k in props:
                validate(v, props[k], f"{path}.{k}")
    if isinstance(instance, list) and "items" in schema:
        if "minItems" in schema:
            assert len(instance) >= schema["minItems"], f"{path}: too few items"
        if "maxItems" in schema:
            assert len(instance) <= schema["maxItems"], f"{path}: too many items"
        for i, v in enumerate(instance):
            validate(v, schema["items"], f"{path}[{i}]")


_VALIDATORS: dict[int, tuple] = {}


def check(instance, schema: dict) -> None:
    try:
        import jsonschema
    except ImportError:
        jsonschema = None
    if jsonschema is None:
        validate(instance, schema)
        return
    v = _VALIDATORS.get(id(schema))
    if v is None:  # jsonschema.validate() checks the schema itself on every call: once here
        cls = jsonschema.validators.validator_for(schema)
        cls.check_schema(schema)
        v = _VALIDATORS[id(schema)] = (cls(schema), schema)
    v[0].validate(instance)


def test_validator_rejects_what_it_should():
    s = {"type": "object", "properties": {"a": {"type": "integer"}}, "required": ["a"]}
    validate({"a": 1}, s)
    for bad in ({}, {"a": 1.5}, {"a": True}, []):
        try:
            validate(bad, s)
        except AssertionError:
            continue
        raise AssertionError(f"{bad!r} passed")
