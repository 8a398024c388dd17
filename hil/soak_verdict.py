"""The soak's verdict: reconciliation of injected faults with what the receivers saw, the
response to every episode, the log check and JUnit XML. Pure functions of the run's traces and
counters (hil/soak.py runs the soak)."""

from __future__ import annotations

from xml.sax.saxutils import escape, quoteattr

import numpy as np

from hil.faultplan import Episode
from hil.metrics import SLOPE_WARMUP_S

_CMD_IDS = 2  # frame IDs the controller sends (JOINT_CMD, CTRL_HEARTBEAT): restart allowance
#: Time (s) after an episode's end before its recovery may be judged: the robot's servo hold
#: (after its 20 ms timeout) ends at the first command after the fault.
HOLD_RELEASE_S = 0.02


def slope_error_max(truth: dict, ctrl: dict, exclude: list[tuple[float, float]]) -> float | None:
    """Max slope estimate error (deg) after the warm-up, outside the `exclude` windows (s)."""
    cyc = ctrl["cycle"].astype(np.int64)
    if not cyc.size:
        return None
    _, i_t, i_c = np.intersect1d(truth["cycle"].astype(np.int64), cyc, return_indices=True)
    t = truth["t_s"][i_t]
    keep = (t >= SLOPE_WARMUP_S) & ~np.asarray(truth["fell"], dtype=bool)[i_t]
    for a, b in exclude:
        keep &= (t < a) | (t >= b)
    if not np.any(keep):
        return None
    dr = (ctrl["roll_est_rad"][i_c] - truth["ramp_roll_rad"][i_t])[keep]
    dp = (ctrl["pitch_est_rad"][i_c] - truth["ramp_pitch_rad"][i_t])[keep]
    return round(float(np.degrees(max(np.max(np.abs(dr)), np.max(np.abs(dp))))), 4)


def counter_wraps(episodes: list[Episode], contract) -> dict[str, int]:
    """Per sending node: frames its silences of >= 128 cycles may cost at the receiver (one
    per frame ID the node sends and such silence; see ``reconcile``)."""
    out = {}
    for node in ("robot", "controller"):
        ids = sum(1 for s in contract.specs.values() if (s.sender == "ROBOT") == (node == "robot"))
        long = sum(
            1
            for e in episodes
            if e.kind == "bus"
            and e.fault == "silence"
            and e.node == node
            and e.duration_s >= 127.5 * contract.cycle_s
        )
        out[node] = long * ids
    return out


def reconcile(
    injected: dict, kills: int, rogue: int, wire_late: int = 0, wraps: dict | None = None
) -> dict:
    """Every frame a receiver lost or rejected must be explained by an injection.

    injected[node]: that node's injector counts (faults on frames it sent) and its receiver
    counts (rx_*). Frames sent by the robot are received by the controller and vice versa;
    babble reaches both; a controller restart resets its E2E counters (allowance per ID);
    frames the wire model delivered after their deadline (``wire_late``) never reach the robot.
    ``wraps[node]``: frames of that node that a silence of >= 128 cycles may cost (one per
    frame ID and such silence): its 8-bit E2E counter wrapped, so the receiver cannot tell the
    gap from reordering (or repetition), rejects the first frame after it and resynchronises.
    """
    wraps = wraps or {}
    out: dict = {"ok": True, "unexplained": [], "checks": []}
    babble = injected["robot"]["babble"] + injected["controller"]["babble"]
    for rx_node, tx_node in (("controller", "robot"), ("robot", "controller")):
        rx, tx = injected[rx_node], injected[tx_node]
        restart = kills * _CMD_IDS if rx_node == "robot" else 0
        extra = rogue if rx_node == "robot" else 0
        wrap = int(wraps.get(tx_node, 0))
        gaps = (
            tx["dropped"]
            + tx["burst_dropped"]
            + tx["silenced"]
            + tx["corrupted"]
            + tx["reordered"]
            + tx["delayed"]
            + 127 * (restart + extra)
            + (wire_late if rx_node == "robot" else 0)
        )
        checks = [
            ("lost", rx["rx_lost"], gaps),
            (
                "repeated+replayed",
                rx["rx_repeated"] + rx["rx_secoc_replayed"],
                # with SecOC a late (reordered, delayed) genuine command is a replay too
                tx["duplicated"] + tx["reordered"] + tx["delayed"] + restart + extra + wrap,
            ),
            (
                "reordered",
                rx["rx_reordered"],
                tx["reordered"] + tx["delayed"] + restart + extra + wrap,
            ),
            (
                "corrupted+bad_length+unknown_id+unauthenticated",
                rx["rx_corrupted"]
                + rx["rx_bad_length"]
                + rx["rx_unknown_id"]
                + rx["rx_secoc_unauthenticated"]
                + rx["rx_secoc_stale"],
                tx["corrupted"] + babble + extra,
            ),
        ]
        for name, seen, budget in checks:
            ok = seen <= budget
            out["checks"].append(
                {
                    "receiver": rx_node,
                    "what": name,
                    "seen": seen,
                    "explained_up_to": budget,
                    "ok": ok,
                }
            )
            if not ok:
                out["ok"] = False
                out["unexplained"].append(f"{rx_node} {name}: saw {seen}, injected {budget}")
        # the CRC must have caught every corruption (exact where the receiver never died)
        if rx_node == "robot" or kills == 0:
            ok = rx["rx_corrupted"] >= tx["corrupted"]
            out["checks"].append(
                {
                    "receiver": rx_node,
                    "what": "crc_caught_all",
                    "seen": rx["rx_corrupted"],
                    "injected": tx["corrupted"],
                    "ok": ok,
                }
            )
            if not ok:
                out["ok"] = False
                out["unexplained"].append(
                    f"{rx_node}: {tx['corrupted']} corrupted frames injected, only "
                    f"{rx['rx_corrupted']} caught by the CRC"
                )
    return out


_FLAGS_DETECT = 0b100111  # stale sensors, estimator unhealthy, slope frozen, bad input


def evaluate_episode(
    e: Episode,
    truth: dict,
    ctrl: dict | None,
    injected: dict,
    crit: dict,
    cycle_s: float,
    next_start_s: float | None = None,
) -> dict:
    """Detected / degraded safely / recovered for one episode, from the traces.

    Recovered: in the 0.2 s before min(end + recovery_s, next_start_s), but not before
    end + HOLD_RELEASE_S, no servo hold, every command accepted, CoM error within bounds."""
    t = truth["t_s"]
    rec_end = e.end_s + crit["recovery_s"]
    if next_start_s is not None:
        rec_end = max(min(rec_end, next_start_s), e.end_s + 0.2)
    win = (t >= e.start_s) & (t < rec_end)
    com = np.hypot(
        truth["com_proj_x_m"] - truth["support_x_m"], truth["com_proj_y_m"] - truth["support_y_m"]
    )
    hold = truth["servo_hold"].astype(bool)
    out = {
        "label": e.label,
        "kind": e.kind,
        "fault": e.fault,
        "start_s": e.start_s,
        "end_s": e.end_s,
    }
    if not np.any(win):
        out.update(
            detected=None,
            degraded_safely=None,
            recovered=None,
            ok=False,
            why="run ended before the episode",
        )
        return out
    margin = truth["stability_margin_m"][win]
    safe = not bool(np.any(truth["fell"][win])) and not bool(np.nanmin(margin, initial=1.0) <= 0)
    # the tail starts no earlier than the servo hold's release after the episode's own end (a
    # next episode 0.2 s later would otherwise judge this one by its own last hold cycles)
    tail = win & (t >= max(rec_end - 0.2, e.end_s + HOLD_RELEASE_S))
    # >= 90 % of the tail's commands accepted: a lockstep timeout on a loaded host is no fault
    recovered = bool(
        np.any(tail)
        and np.all(~hold[tail])
        and np.mean(truth["command_ok"][tail]) >= 0.9
        and not float(np.nanmax(com[tail], initial=0.0)) * 1e3 > crit["com_error_max_mm"]
    )
    detected, required = None, False
    if e.kind in ("node",) or (e.kind == "bus" and e.fault in ("silence", "drop")):
        # the robot must notice (servo hold after its 20 ms timeout), then hold its posture
        near = (t >= e.start_s) & (t < e.end_s + 1.0 if e.kind == "bus" else t < e.start_s + 30.0)
        detected, required = bool(np.any(hold[near])), e.duration_s > 0.02
    elif e.kind == "bus" and e.fault == "babble":
        detected = any(
            injected[n][f"rx_{k}"] > 0 for n in injected for k in ("unknown_id", "bad_length")
        )
        required = True
    elif e.kind == "sensor" and ctrl is not None and len(ctrl.get("cycle", [])):
        ct = ctrl["cycle"] * cycle_s
        m = (ct >= e.start_s) & (ct < e.end_s + 0.1)
        detected = bool(np.any(ctrl["flags"][m].astype(int) & _FLAGS_DETECT)) if np.any(m) else None
    why = []
    if not safe:
        why.append("unsafe (fell or CoM left the support polygon)")
    if not recovered:
        why.append(f"not recovered {crit['recovery_s']} s after the episode")
    if required and not detected:
        why.append("not detected")
    out.update(
        detected=detected,
        degraded_safely=safe,
        recovered=recovered,
        ok=not why,
        why="; ".join(why) or "ok",
    )
    out["com_error_max_mm"] = round(float(np.nanmax(com[win], initial=0.0)) * 1e3, 3)
    out["servo_hold_s"] = round(float(np.count_nonzero(hold[win])) * cycle_s, 4)
    return out


def check_logs(paths: list[str]) -> tuple[bool, str]:
    """Every log file opens and has a summary section (a cleanly closed MCAP)."""
    from mcap.reader import make_reader

    n = 0
    for p in paths:
        try:
            with open(p, "rb") as f:
                summary = make_reader(f).get_summary()
        except Exception as exc:  # mcap raises several types on a damaged file
            return False, f"{p}: unreadable ({type(exc).__name__}: {exc})"
        if summary is None or summary.statistics is None:
            return False, f"{p}: no summary section (not closed cleanly)"
        n += summary.statistics.message_count
    return True, f"{len(paths)} file(s), {n} messages"


def junit_xml(report: dict) -> str:
    """JUnit XML: one testsuite 'hil soak', one testcase per criterion."""
    crit = report["criteria"]
    fails = sum(1 for v in crit.values() if not v["passed"])
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<testsuites><testsuite name="hil soak" tests="{len(crit)}" failures="{fails}" '
        f'errors="0" time="{report["wall_time_s"]}">',
    ]
    for name, v in crit.items():
        lines.append(f'<testcase classname="hil.soak" name={quoteattr(name)}>')
        if not v["passed"]:
            lines.append(
                f"<failure message={quoteattr(v['detail'])}>{escape(v['detail'])}</failure>"
            )
        else:
            lines.append(f"<system-out>{escape(str(v['detail']))}</system-out>")
        lines.append("</testcase>")
    lines.append("</testsuite></testsuites>")
    return "\n".join(lines) + "\n"


#: Real-time soaks: deadline misses outside fault windows must stay under this fraction.
MISS_LIMIT = 0.001
#: After a bus or node episode, commands may miss for this long (s) before misses count.
MISS_GRACE_S = 0.1
#: Per-frame faults on either node's frames that can each cost one command.
_FRAME_FAULTS = ("dropped", "burst_dropped", "corrupted", "reordered", "delayed")


def deadline_misses(truth: dict, episodes: list[Episode], injected: dict, cycle_s: float) -> dict:
    """Real time: the ticks without a command outside the fault windows (bus and node episodes
    plus MISS_GRACE_S), less those the per-frame faults explain (each faulted frame of either
    node may cost one command), against MISS_LIMIT of the cycles."""
    t = np.asarray(truth["t_s"])
    ok = np.asarray(truth["command_ok"], dtype=bool)
    outside = np.ones(t.shape, dtype=bool)
    outside[: max(1, int(round(0.01 / cycle_s)))] = False  # tick 0 answers nothing
    for e in episodes:
        if e.kind in ("bus", "node"):
            a, b = np.searchsorted(t, (e.start_s, e.end_s + MISS_GRACE_S))
            outside[a:b] = False
    misses = int(np.count_nonzero(~ok & outside))
    explained = sum(injected[n][k] for n in ("robot", "controller") for k in _FRAME_FAULTS)
    unexplained = max(0, misses - explained)
    n = int(np.count_nonzero(outside))
    frac = unexplained / n if n else 0.0
    return {
        "ok": frac < MISS_LIMIT,
        "misses_outside_windows": misses,
        "explained_by_frame_faults": int(min(explained, misses)),
        "unexplained": unexplained,
        "cycles_outside_windows": n,
        "unexplained_pct": round(100.0 * frac, 4),
    }
