"""PNG plots of an Analysis (matplotlib, Agg backend). Degrees and millimetres at this edge."""

from __future__ import annotations

import os

import numpy as np

from hil.analysis.metrics import Analysis


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _empty(ax, what: str) -> None:
    ax.text(0.5, 0.5, f"no {what} in this log", ha="center", va="center", transform=ax.transAxes)


def plot_all(an: Analysis, out_dir: str) -> dict[str, str]:
    """Write every plot into out_dir; return {name: path}."""
    import warnings

    os.makedirs(out_dir, exist_ok=True)
    plt = _plt()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # empty legends of channels not logged
        return _plot_all(an, out_dir, plt)


def _plot_all(an: Analysis, out_dir: str, plt) -> dict[str, str]:
    out = {}

    def save(fig, name: str) -> None:
        path = os.path.join(out_dir, f"{name}.png")
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        plt.close(fig)
        out[name] = path

    # 1. true vs estimated slope
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    s, tr = an.slope.array(), an.slope_truth.array()
    for i, (ax, name) in enumerate(zip(axes, ("roll", "pitch"), strict=True)):
        if len(tr):
            ax.plot(tr[:, 0], np.degrees(tr[:, 1 + i]), "k-", lw=1.2, label=f"true {name}")
        if len(s):
            ax.plot(s[:, 0], np.degrees(s[:, 3 + i]), "C1-", lw=1, label=f"estimated {name}")
        if not len(tr) and not len(s):
            _empty(ax, "slope")
        ax.set_ylabel(f"{name} (deg)")
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1].set_xlabel("simulated time (s)")
    axes[0].set_title("Ramp slope: ground truth vs controller estimate")
    save(fig, "slope")

    # 2. CoM projection against the support polygon, over time and as an XY trace
    c = an.com.array()
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    if len(c):
        axes[0].plot(c[:, 0], c[:, 1] * 1e3, "C0-", lw=1)
        ok = np.isfinite(c[:, 2])
        axes[1].plot(c[ok, 0], c[ok, 2] * 1e3, "C2.-", lw=1, ms=2)
        axes[1].axhline(0, color="r", lw=0.8)
    else:
        _empty(axes[0], "ground truth")
    axes[0].set_ylabel("CoM proj. to support\ncentre (mm)")
    axes[1].set_ylabel("stability margin (mm)\n<0: outside")
    axes[1].set_xlabel("simulated time (s)")
    axes[0].set_title("Gravity projection of the CoM against the support polygon")
    for ax in axes:
        ax.grid(alpha=0.3)
    save(fig, "com_time")

    fig, ax = plt.subplots(figsize=(6, 6))
    xy = an.xy.array()
    for i, (_, poly) in enumerate(an.polygons):
        if len(poly):
            p = np.vstack([poly, poly[:1]]) * 1e3
            ax.plot(p[:, 0], p[:, 1], "g-", lw=1, alpha=0.35 if i else 0.9,
                    label="support polygon" if i == 0 else None)  # fmt: skip
    if len(xy):
        ax.plot(xy[:, 0] * 1e3, xy[:, 1] * 1e3, "C0-", lw=0.8, label="CoM projection")
        ax.plot(xy[:, 2] * 1e3, xy[:, 3] * 1e3, "k+", ms=4, alpha=0.3, label="support centre")
    else:
        _empty(ax, "ground truth")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("world x (mm)")
    ax.set_ylabel("world y (mm)")
    ax.set_title("CoM projection, XY (polygons every ~5 s)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, "com_xy")

    # 3. joint targets and positions
    names = list(an.joints)
    n = max(1, len(names))
    fig, axes = plt.subplots(n, 1, figsize=(9, 1.6 * n + 1), sharex=True, squeeze=False)
    for ax, j in zip(axes[:, 0], names, strict=False):
        a = an.joints[j].array()
        ax.plot(a[:, 0], np.degrees(a[:, 1]), "C3-", lw=1, label="target (JOINT_CMD)")
        ax.plot(a[:, 0], np.degrees(a[:, 2]), "C0-", lw=1, label="position (JOINT_FB)")
        ax.set_ylabel(f"{j}\n(deg)", fontsize=8)
        ax.grid(alpha=0.3)
    if not names:
        _empty(axes[0, 0], "decoded joint signals")
    else:
        axes[0, 0].legend(fontsize=7, loc="upper right")
    axes[-1, 0].set_xlabel("log time (s)")
    axes[0, 0].set_title("Joint targets and positions (decoded from the bus)")
    save(fig, "joints")

    # 4. cycle-time histogram and deadline misses
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    h, edges = an.compute.hist()
    if h.size:
        axes[0].bar(edges[:-1], h, width=np.diff(edges), align="edge", color="C0")
        axes[0].set_yscale("log")
        for q, col in ((50, "g"), (99, "r")):
            v = an.compute.percentile(q)
            axes[0].axvline(v, color=col, lw=1, label=f"p{q} {v:.0f} us")
        axes[0].legend(fontsize=8)
    else:
        _empty(axes[0], "controller compute times")
    axes[0].set_xlabel("controller compute time (us)")
    axes[0].set_ylabel("cycles")
    axes[0].set_title("Cycle time")
    m = an.misses.array()
    if len(m):
        axes[1].step(m[:, 0], m[:, 1], where="post", label="deadline misses")
        axes[1].step(m[:, 0], m[:, 2], where="post", label="command timeouts")
        axes[1].step(m[:, 0], m[:, 3], where="post", label="late commands")
        axes[1].legend(fontsize=8)
    else:
        _empty(axes[1], "emulator counters")
    axes[1].set_xlabel("simulated time (s)")
    axes[1].set_ylabel("running total")
    axes[1].set_title("Deadline misses")
    for ax in axes:
        ax.grid(alpha=0.3)
    save(fig, "cycle_time")

    # 5. the robot node's timing: SYNC period jitter, over time, work and command latency
    _timing_plot(an, plt, save)

    # 6. bus load and frame loss
    fig, axes = plt.subplots(2, 1, figsize=(9, 5), sharex=True)
    ld = an.load.array()
    if len(ld):
        axes[0].plot(ld[:, 0], ld[:, 1], "C0-", lw=1, label="measured (frames on the bus)")
    worst = an.summary.get("bus_load_pct")
    if worst is not None:
        axes[0].axhline(worst, color="r", lw=1, ls="--", label=f"worst case (DBC) {worst}%")
    axes[0].set_ylabel("bus load (%)")
    axes[0].legend(fontsize=8)
    lo = an.loss.array()
    if len(lo):
        for i, lab in enumerate(("robot rx lost", "robot rx rejected", "controller rx lost",
                                 "controller rx rejected")):  # fmt: skip
            axes[1].step(lo[:, 0], lo[:, 1 + i], where="post", label=lab)
        axes[1].legend(fontsize=8)
    else:
        _empty(axes[1], "receiver counters")
    axes[1].set_ylabel("frames (running total)")
    axes[1].set_xlabel("log time (s)")
    axes[0].set_title("Bus load and frame loss")
    for ax in axes:
        ax.grid(alpha=0.3)
    save(fig, "bus")
    return out


#: Jitter axes are linear within +-LINTHRESH_US of zero and logarithmic beyond (symlog): the
#: microseconds of a real-time run and the milliseconds of a stall on one axis.
LINTHRESH_US = 100.0


def _us(x: float, _pos=None) -> str:
    a = abs(x)
    for div, unit in ((1e6, "M"), (1e3, "k")):
        if a >= div:
            return f"{x / div:g}{unit}"
    return f"{x:g}"


def _symlog_axis(ax, which: str, lo: float, hi: float) -> None:
    """A symlog axis with ticks at 0, +-LINTHRESH_US / 2 and the decades from LINTHRESH_US."""
    from matplotlib.ticker import FuncFormatter, NullLocator

    getattr(ax, f"set_{which}scale")("symlog", linthresh=LINTHRESH_US)
    ticks = [0.0, LINTHRESH_US / 2, -LINTHRESH_US / 2]
    d = LINTHRESH_US
    while d <= max(abs(lo), abs(hi)):
        ticks += [d, -d]
        d *= 10
    axis = getattr(ax, f"{which}axis")
    lo, hi = min(lo, 0.0), max(hi, 0.0)
    axis.set_ticks(sorted(t for t in ticks if lo <= t <= hi))  # inside: no view expansion
    axis.set_major_formatter(FuncFormatter(_us))
    axis.set_minor_locator(NullLocator())


def _symlog_edges(lo: float, hi: float) -> np.ndarray:
    """Histogram bin edges covering [lo, hi] (us): 1 us wide within +-LINTHRESH_US, 20 per
    decade beyond."""
    lin = np.arange(-LINTHRESH_US, LINTHRESH_US + 0.5, 1.0)
    out = [lin]
    top = max(abs(lo), abs(hi), LINTHRESH_US)
    if top > LINTHRESH_US:
        n = int(np.ceil(20 * np.log10(top / LINTHRESH_US))) + 1
        tail = LINTHRESH_US * np.logspace(0, n / 20, n + 1)[1:]
        if hi > LINTHRESH_US:
            out.append(tail[: int(np.searchsorted(tail, hi)) + 1])
        if lo < -LINTHRESH_US:
            out.insert(0, -tail[: int(np.searchsorted(tail, -lo)) + 1][::-1])
    e = np.concatenate(out)
    first = max(int(np.searchsorted(e, lo, side="right")) - 1, 0)
    last = min(int(np.searchsorted(e, hi, side="left")), len(e) - 1)
    return e[first : max(last, first + 1) + 1]


def _timing_plot(an: Analysis, plt, save) -> None:
    cyc = an.cycle_us
    fig = plt.figure(figsize=(10, 7.5))
    gs = fig.add_gridspec(2, 2)
    ax_h, ax_w, ax_t = (
        fig.add_subplot(gs[0, 0]),
        fig.add_subplot(gs[0, 1]),
        fig.add_subplot(gs[1, :]),
    )
    v, c = an.sync_period.values()
    if v.size:
        x = v - cyc
        edges = _symlog_edges(float(x.min()), float(x.max()))
        h, _ = np.histogram(x, bins=edges, weights=c)
        ax_h.stairs(h, edges, fill=True, color="C0")
        _symlog_axis(ax_h, "x", float(edges[0]), float(edges[-1]))
        ax_h.set_xlim(edges[0], edges[-1])
        ax_h.set_yscale("log")
        for q, col in ((50, "g"), (99, "r"), (100, "k")):
            p = an.sync_period.percentile(q)
            lab = "max" if q == 100 else f"p{q}"
            ax_h.axvline(p - cyc, color=col, lw=1, ls="--", label=f"{lab} {p - cyc:+.1f} us")
        ax_h.legend(fontsize=8)
    else:
        _empty(ax_h, "SYNC periods")
    ax_h.set_xlabel(f"SYNC period - cycle period ({cyc:.0f} us), us")
    ax_h.set_ylabel("periods")
    ax_h.set_title("SYNC period jitter")
    drew = False
    for hist, name, col in ((an.busy, "robot work", "C1"), (an.latency, "command latency", "C2")):
        v, c = hist.values()
        if not v.size:
            continue
        lo, hi = max(float(v.min()), 1.0), max(float(v.max()), 2.0)
        edges = np.geomspace(lo, hi, max(2, int(40 * np.log10(hi / lo)) + 2))
        h, _ = np.histogram(np.clip(v, lo, hi), bins=edges, weights=c)
        p99 = hist.percentile(99)
        ax_w.stairs(h, edges, color=col, lw=1.2, label=f"{name} (p99 {p99:.0f} us)")
        drew = True
    if drew:
        ax_w.axvline(cyc, color="r", lw=1, ls="--", label=f"cycle period {cyc:.0f} us")
        ax_w.set_xscale("log")
        ax_w.set_yscale("log")
        ax_w.legend(fontsize=8)
    else:
        _empty(ax_w, "robot work or command latency")
    ax_w.set_xlabel("us after SYNC(k) (work: until the next sensors are ready)")
    ax_w.set_ylabel("cycles")
    ax_w.set_title("Robot work and command latency")
    e = an.period_time.array()
    if len(e):
        t = e[:, 0]
        if an.period_time.width > 1:
            ax_t.fill_between(t, e[:, 1] - cyc, e[:, 2] - cyc, step="post", color="C0",
                              alpha=0.35, lw=0,
                              label=f"min..max of {an.period_time.width} periods")  # fmt: skip
            ax_t.step(t, e[:, 3] - cyc, where="post", color="C0", lw=0.8, label="mean")
        else:
            ax_t.plot(t, e[:, 3] - cyc, "C0-", lw=0.6, label="each period")
        ax_t.axhline(0, color="k", lw=0.6)
        _symlog_axis(ax_t, "y", float(np.min(e[:, 1]) - cyc), float(np.max(e[:, 2]) - cyc))
        ax_t.legend(fontsize=8, loc="upper right")
    else:
        _empty(ax_t, "SYNC periods")
    ax_t.set_xlabel("simulated time (s)")
    ax_t.set_ylabel("SYNC period - cycle (us)")
    ax_t.set_title("SYNC period over the run")
    for ax in (ax_h, ax_w, ax_t):
        ax.grid(alpha=0.3)
    save(fig, "sync_period")
