"""Run metrics from the emulator's truth trace and the controller's trace, joined by cycle."""

from __future__ import annotations

import numpy as np

#: The estimator is given this long to converge before slope errors count (s).
SLOPE_WARMUP_S = 2.0


def _mm(x: float | None) -> float | None:
    return None if x is None else round(float(x) * 1e3, 3)


def _before_fall(truth: dict) -> np.ndarray:
    """Mask of the cycles before the first fall (all cycles if the robot never fell)."""
    fell = np.asarray(truth["fell"], dtype=bool)
    mask = np.ones(fell.shape, dtype=bool)
    if fell.any():
        mask[int(np.argmax(fell)) :] = False
        mask[: max(1, int(np.argmax(fell)))] = True
    return mask


def sync_period_stats(wall_s) -> dict:
    """SYNC period p50/p99/max (us) from the wall times (s) at which each SYNC went out."""
    keys = ("sync_period_p50_us", "sync_period_p99_us", "sync_period_max_us")
    if wall_s is None or len(wall_s) < 2:
        return dict.fromkeys(keys)
    period_us = np.diff(np.asarray(wall_s, dtype=float)) * 1e6
    p50, p99 = np.percentile(period_us, (50, 99))
    return dict(zip(keys, (round(float(v), 1) for v in (p50, p99, period_us.max())), strict=True))


def summarise(emu: dict, truth: dict, ctrl: dict | None, ctrl_trace: dict | None) -> dict:
    """The `hil run --json` object (keys documented in the README)."""
    com_err = np.hypot(
        truth["com_proj_x_m"] - truth["support_x_m"], truth["com_proj_y_m"] - truth["support_y_m"]
    )
    # Before a fall these are meaningful; after it the robot is on the floor.
    timing = sync_period_stats(truth.get("wall_s"))  # the whole run, fallen or not
    up = _before_fall(truth)
    if not up.all():  # (no copies of the whole trace when the robot stood)
        com_err = com_err[up]
        truth = {k: v[up] for k, v in truth.items()}
    ok = bool(com_err.size) and bool(np.any(np.isfinite(com_err)))
    out = {
        "fell": bool(emu["fell"]),
        "fell_at_s": emu.get("fell_at_s"),
        "sim_time_s": emu["sim_time_s"],
        "wall_time_s": emu["wall_time_s"],
        "realtime_factor": emu["realtime_factor"],
        "com_error_rms_mm": _mm(np.sqrt(np.nanmean(com_err**2))) if ok else None,
        "com_error_max_mm": _mm(np.nanmax(com_err)) if ok else None,
        "stability_margin_min_mm": _mm(np.nanmin(truth["stability_margin_m"])) if ok else None,
        "slope_error_rms_deg": None,
        "slope_error_max_deg": None,
        "cycle_time_p50_us": None,
        "cycle_time_p99_us": None,
        "deadline_misses": emu["deadline_misses"],
        **{
            f"{name}_{q}_us": emu.get(f"{name}_{q}_us")
            for name in ("emulator_busy", "command_latency", "answer_latency")
            for q in ("p50", "p99", "max")
        },
        "latency_budget_us": emu.get("latency_budget_us"),
        "answer_over_budget_pct": emu.get("answer_over_budget_pct"),
        "warnings": list(emu.get("warnings") or []),
        "commands_late": emu.get("commands_late", 0),
        "commands_timed_out": emu.get("commands_timed_out", 0),
        **timing,
        "frames_lost": emu["frames_lost"],
        "frames_rejected": emu["frames_rejected"],
        "bus_load_pct": None,
        "foot_slip_max_mm": _mm(np.max(truth["foot_slip_m"])) if com_err.size else None,
        "log": None,
    }
    if ctrl is not None:
        out["cycle_time_p50_us"] = ctrl.get("cycle_time_p50_us")
        out["cycle_time_p99_us"] = ctrl.get("cycle_time_p99_us")
        out["frames_lost"] += ctrl.get("frames_lost", 0)
        out["frames_rejected"] += ctrl.get("frames_rejected", 0)
    if ctrl_trace is not None and len(ctrl_trace.get("cycle", [])):
        cyc = ctrl_trace["cycle"].astype(np.int64)
        tcyc = truth["cycle"].astype(np.int64)
        _, i_t, i_c = np.intersect1d(tcyc, cyc, return_indices=True)
        keep = truth["t_s"][i_t] >= SLOPE_WARMUP_S
        if np.any(keep):
            dr = ctrl_trace["roll_est_rad"][i_c] - truth["ramp_roll_rad"][i_t]
            dp = ctrl_trace["pitch_est_rad"][i_c] - truth["ramp_pitch_rad"][i_t]
            dr, dp = dr[keep], dp[keep]
            out["slope_error_rms_deg"] = round(
                float(np.degrees(np.sqrt(np.mean((dr**2 + dp**2) / 2.0)))), 4
            )
            out["slope_error_max_deg"] = round(
                float(np.degrees(max(np.max(np.abs(dr)), np.max(np.abs(dp))))), 4
            )
    return out
