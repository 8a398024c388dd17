"""`hil soak --controller-cmd`: a controller program of the user's soaked like ours.

The program is examples/python_controller (written from docs/protocol.md with stock python-can
and cantools, nothing of this project imported) on udp_multicast; the judge is the robot's
side: its truth, its receiver counts and the faults injected on both nodes' frames (the
program's transmitter faults are applied where the robot receives them,
canlink.faults.ReceiveFaults). The C controller is soaked in the SocketCAN guest
(tests/test_c_controller*.py).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from canlink.faults import BusFaultConfig, FaultyBus, ReceiveFaults
from hil.errors import UserError
from hil.session.external import controller_argv

ROOT = Path(__file__).resolve().parents[1]
PY_CONTROLLER = ROOT / "examples" / "python_controller" / "hoap3_ctl.py"
GROUP = "ff11:7079:7468:6f6e:6465:6d6f:6d63:6173"
RAMP = "sine:roll_amp=0,pitch_amp=12,period=20,ramp_in=2"


def _port(offset: int) -> int:
    return 20000 + (os.getpid() * 13 + 9000 + offset) % 20000


def test_placeholders_are_filled_from_the_bus_spec():
    argv = controller_argv(
        "ctl --if {interface} --b '{bus}' -p {port} {profile}", f"udp_multicast:{GROUP}@4321", "fd"
    )
    assert argv == [
        "ctl",
        "--if",
        f"{GROUP}@4321",
        "--b",
        f"udp_multicast:{GROUP}@4321",
        "-p",
        "4321",
        "fd",
    ]
    assert controller_argv("c {interface} {port}", "socketcan:vcan0", "classic") == [
        "c",
        "vcan0",
        "",
    ]


@pytest.mark.parametrize(
    "cmd, match",
    [("", "empty"), ("ctl {nope}", "unknown placeholder 'nope'"), ("ctl 'open", "quotation")],
)
def test_bad_commands_are_one_line_errors(cmd, match):
    with pytest.raises(UserError, match=match) as info:
        controller_argv(cmd, "socketcan:vcan0", "fd")
    assert "\n" not in str(info.value)


def test_receive_faults_drop_and_duplicate_frames_of_the_given_ids_only():
    """The other node's transmitter faults, on this node's receive side: counted as a
    FaultyBus counts them, and what arrives is what such a transmitter would have sent."""
    chan = f"rxfaults-{os.getpid()}"
    peer, me = (
        can.Bus(interface="virtual", channel=chan),
        can.Bus(interface="virtual", channel=chan),
    )
    cfg = BusFaultConfig(loss_prob=0.3, duplicate_prob=0.2)
    made = []

    def make(sink):
        made.append(FaultyBus(sink, cfg, np.random.default_rng(5)))
        return made[0]

    rx = ReceiveFaults(me, ids=[0x100], make_faulty=make)
    for i in range(400):
        peer.send(can.Message(arbitration_id=0x100, data=[i % 256, i // 256], is_extended_id=False))
        peer.send(can.Message(arbitration_id=0x200, data=[1], is_extended_id=False))
    got = []
    while (m := rx.recv(timeout=0.05)) is not None:
        got.append(m)
    fb = made[0]
    cmd = [m for m in got if m.arbitration_id == 0x100]
    other = [m for m in got if m.arbitration_id == 0x200]
    assert len(other) == 400  # untouched
    assert fb.counts["dropped"] > 60 and fb.counts["duplicated"] > 40
    assert len(cmd) == 400 - fb.counts["dropped"] + fb.counts["duplicated"]
    rx.shutdown()
    peer.shutdown()


EXT_PLAN = """
name = "external"
description = "frame faults on both nodes, a controller silence and a kill"
[criteria]
com_error_max_mm = 25.0
slope_error_max_deg = 6.0
recovery_s = 2.0
stall_s = 120.0
[bus.robot]
loss_prob = 2e-4
corrupt_prob = 2e-4
duplicate_prob = 2e-4
[bus.controller]
loss_prob = 5e-4
corrupt_prob = 5e-4
duplicate_prob = 5e-4
[[episode]]
kind = "bus"
fault = "silence"
node = "controller"
duration_s = 0.03
every_s = 1000
first_s = 3.0
[[episode]]
kind = "node"
fault = "kill"
node = "controller"
duration_s = 0.1
every_s = 1000
first_s = 5.0
"""


@pytest.mark.slow
def test_a_third_party_python_controller_is_soaked_through_its_command(tmp_path):
    dbc = tmp_path / "hoap3_fd.dbc"
    assert subprocess.run([sys.executable, "-m", "hil.cli", "dbc", "-o", str(dbc)]).returncode == 0
    plan = tmp_path / "ext.toml"
    plan.write_text(EXT_PLAN)
    cmd = f"{sys.executable} {PY_CONTROLLER} --dbc {dbc} --bus {{bus}}"
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "soak", "--duration", "9", "--faults", str(plan),
         "--ramp", RAMP, "--no-log", "--json", "--controller-cmd", cmd,
         "--bus", f"udp_multicast:{GROUP}@{_port(1)}"],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    rep = json.loads(proc.stdout.strip().splitlines()[-1])
    assert rep["controller"] == "external" and rep["controller_cmd"][0] == sys.executable
    assert rep["passed"], {k: v for k, v in rep["criteria"].items() if not v["passed"]}
    assert proc.returncode == 0
    inj = rep["counters"]
    # the program's frames were faulted on their way to the robot, and the robot saw it
    assert inj["controller"]["dropped"] + inj["controller"]["corrupted"] > 0
    assert inj["robot"]["rx_corrupted"] >= inj["controller"]["corrupted"]
    assert rep["reconciliation"]["ok"]
    # the kill: the program was killed and started again; the robot held in the gap
    (kill,) = [e for e in rep["episodes"] if e["fault"] == "kill"]
    assert kill["ok"] and kill["detected"] and 0.06 <= kill["servo_hold_s"] <= 0.15, kill
    assert rep["kills"][0]["restart_t_s"] == pytest.approx(5.1)
    last = json.loads(rep["controller_output"][-1])  # the second run's own counters
    assert 3000 < last["cycles"] < 4500, last  # it ran from 5.1 s to the end


def test_a_program_that_does_not_exist_is_a_one_line_error():
    proc = subprocess.run(
        [sys.executable, "-m", "hil.cli", "soak", "--duration", "2", "--controller-cmd",
         "/no/such/controller --bus {bus}"],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert proc.returncode == 2
    assert len(proc.stderr.strip().splitlines()) == 1 and "/no/such/controller" in proc.stderr
