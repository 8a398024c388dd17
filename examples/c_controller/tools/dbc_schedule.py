"""Write the schedule of a HOAP-3 HIL DBC as a C header: what cantools generate_c_source leaves out.

cantools generates the frame IDs, lengths, GenMsgCycleTime (ms) and the pack/unpack code; this
adds the bus cycle (database attribute HilCycleTime_us), each message's period in bus cycles and
its phase (HilPhase: sent on cycles k with k % period == phase, docs/protocol.md) and its
group (HilGroup), so that nothing of the contract is typed by hand in the C controller.

    python tools/dbc_schedule.py build/hoap3_fd.dbc > build/hoap3_fd_schedule.h
"""

from __future__ import annotations

import sys
from pathlib import Path

import cantools

GROUPS = {
    "sync": "GROUP_SYNC",
    "sensors": "GROUP_SENSORS",
    "status": "GROUP_STATUS",
    "command": "GROUP_COMMAND",
    "heartbeat": "GROUP_HEARTBEAT",
}


def _attr(obj, name: str, default=None):
    attrs = obj.dbc.attributes if obj.dbc is not None else {}
    return attrs[name].value if name in attrs else default


def header(dbc: Path) -> str:
    """The C header text for DBC file `dbc` (prefix = the file's stem, upper case)."""
    db = cantools.database.load_file(str(dbc))
    prefix = dbc.stem.upper()
    cycle_us = int(_attr(db, "HilCycleTime_us", 1000))
    lines = [
        f"/* Generated from {dbc.name} by tools/dbc_schedule.py; do not edit. */",
        f"#ifndef {prefix}_SCHEDULE_H",
        f"#define {prefix}_SCHEDULE_H",
        f"#define {prefix}_CYCLE_US ({cycle_us}u)",
        f'#define {prefix}_PROFILE "{_attr(db, "HilProfile", "")}"',
    ]
    for m in db.messages:
        name = f"{prefix}_{m.name.upper()}"
        period_us = int(round((m.cycle_time or 0) * 1000))
        if period_us <= 0 or period_us % cycle_us:
            raise SystemExit(f"{dbc}: {m.name}: cycle time {m.cycle_time} ms is not a multiple "
                             f"of the {cycle_us} us bus cycle")  # fmt: skip
        group = _attr(m, "HilGroup", "")
        if group not in GROUPS:
            raise SystemExit(f"{dbc}: {m.name}: HilGroup {group!r}; accepted: {sorted(GROUPS)}")
        if len(m.senders) != 1 or m.senders[0] not in ("ROBOT", "CONTROLLER"):
            raise SystemExit(f"{dbc}: {m.name}: senders {m.senders}; accepted ROBOT or CONTROLLER")
        lines += [
            f"#define {name}_SENDER (SENDER_{m.senders[0]})",
            f"#define {name}_PERIOD ({period_us // cycle_us}u)",
            f"#define {name}_PHASE ({int(_attr(m, 'HilPhase', 0))}u)",
            f"#define {name}_GROUP ({GROUPS[group]})",
        ]
        tag = next((s for s in m.signals if s.name == "cycle_tag"), None)
        if tag is not None:
            lines.append(f"#define {name}_TAG_MODULUS ({1 << tag.length}u)")
    lines.append("#endif")
    return "\n".join(lines) + "\n"


USAGE = """usage: python tools/dbc_schedule.py FILE.dbc > FILE_schedule.h

Write the schedule of a HOAP-3 HIL DBC (bus cycle, each message's sender, period in cycles,
phase and group) as C macros named after the file's stem, for the C controller's build.

example:
  hil dbc -o build/hoap3_fd.dbc && python tools/dbc_schedule.py build/hoap3_fd.dbc
"""


def main(argv: list[str]) -> int:
    if argv in (["-h"], ["--help"]):
        print(USAGE, end="")
        return 0
    if len(argv) != 1:
        print(USAGE, end="", file=sys.stderr)
        return 2
    path = Path(argv[0])
    if not path.is_file():
        print(f"dbc_schedule: {path}: no such file; give the DBC `hil dbc -o` wrote",
              file=sys.stderr)  # fmt: skip
        return 2
    try:
        text = header(path)
    except (cantools.database.UnsupportedDatabaseFormatError, OSError, UnicodeError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        print(f"dbc_schedule: {path}: not a DBC cantools reads ({first})", file=sys.stderr)
        return 2
    sys.stdout.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
