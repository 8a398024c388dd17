"""Benchmark: sesc (numba) against Pinocchio for CoM + CoM Jacobian, run by hand.

    .venv/bin/python bench/bench_sesc.py [--batch 10000] [--quick] [--fetch] [--only NAME]

Models: a generated 31-DOF humanoid-like tree (bench/humanoid30.urdf, written if absent),
robot_emu/hoap3.urdf and TALOS (talos_reduced.urdf, 32 DOF, from the example-robot-data corpus
cache of sesc.corpus; `--fetch` fetches it, else TALOS is skipped with a message). Everything
is measured side by side in one process, the two sides alternating block by block; medians of
this thread's CPU time (time.thread_time_ns, so a loaded machine's preemptions do not count;
the batch split across the cores in wall time), warm-up excluded. Ratios and their targets:
  - convenience / hot path: Sesc.com_and_jacobian(q) against sesc.com_jacobian(model, data, q)
    (which leaves the CoM in data.com); also Sesc.com / com_jacobian against the free ones
    (target <= 1.2);
  - hot path / Pinocchio's jacobianCenterOfMass (target <= 1.0);
  - batch: a Python loop over Pinocchio / sesc.com_and_jacobian_batch per configuration
    (target >= 10; also shown on one thread).
Agreement with Pinocchio is checked first on the whole robot (Pinocchio keeps the root link's
inertia in model.inertias[0], outside data.com: added back).
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import sesc

HERE = os.path.dirname(os.path.abspath(__file__))
HUMANOID = os.path.join(HERE, "humanoid30.urdf")
HOAP3 = os.path.join(HERE, os.pardir, "robot_emu", "hoap3.urdf")


def humanoid_urdf() -> str:
    """A 31-revolute-joint humanoid-like tree: legs 2 x 6, torso 3, arms 2 x 7, neck 2; feet,
    hands and head-top frames on fixed joints. Masses roughly those of a 60 kg human."""
    links, joints = [], []

    def link(name, mass, com=(0, 0, 0)):
        if mass <= 0:
            links.append(f'<link name="{name}"/>')
            return
        i = 0.01 * mass
        links.append(
            f'<link name="{name}"><inertial><origin xyz="{com[0]} {com[1]} {com[2]}"/>'
            f'<mass value="{mass}"/><inertia ixx="{i}" iyy="{i * 1.1}" izz="{i * 0.9}" '
            f'ixy="0" ixz="0" iyz="0"/></inertial></link>'
        )

    def joint(name, parent, child, xyz, axis, jtype="revolute"):
        lim = '<limit lower="-1.5" upper="1.5" effort="100" velocity="5"/>'
        ax = f'<axis xyz="{axis}"/>' if jtype != "fixed" else ""
        joints.append(
            f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/>'
            f'<child link="{child}"/><origin xyz="{xyz[0]} {xyz[1]} {xyz[2]}" rpy="0 0 0"/>'
            f"{ax}{lim if jtype != 'fixed' else ''}</joint>"
        )

    link("pelvis", 8.0, (0, 0, 0.05))
    for side, y in (("l", 0.09), ("r", -0.09)):
        chain = [
            ("hip_yaw", "0 0 1", (0, y, -0.05), 1.0),
            ("hip_roll", "1 0 0", (0, 0, 0), 1.0),
            ("hip_pitch", "0 1 0", (0, 0, 0), 7.0),
            ("knee", "0 1 0", (0, 0, -0.42), 3.5),
            ("ankle_pitch", "0 1 0", (0, 0, -0.40), 0.5),
            ("ankle_roll", "1 0 0", (0, 0, 0), 1.0),
        ]
        parent = "pelvis"
        for jn, axis, xyz, mass in chain:
            child = f"{side}_{jn}_link"
            link(child, mass, (0.01, 0, -0.15 if jn in ("hip_pitch", "knee") else -0.02))
            joint(f"{side}_{jn}", parent, child, xyz, axis)
            parent = child
        link(f"{side}_sole", 0.0)
        joint(f"{side}_sole_fixed", parent, f"{side}_sole", (0.03, 0, -0.08), "", "fixed")
    parent = "pelvis"
    for jn, axis, xyz, mass in (
        ("waist_yaw", "0 0 1", (0, 0, 0.1), 2.0),
        ("waist_pitch", "0 1 0", (0, 0, 0.05), 2.0),
        ("waist_roll", "1 0 0", (0, 0, 0.05), 18.0),
    ):
        link(jn + "_link", mass, (0, 0, 0.2 if jn == "waist_roll" else 0.02))
        joint(jn, parent, jn + "_link", xyz, axis)
        parent = jn + "_link"
    torso = parent
    link("neck_yaw_link", 0.5, (0, 0, 0.03))
    joint("neck_yaw", torso, "neck_yaw_link", (0, 0, 0.45), "0 0 1")
    link("head", 4.5, (0.02, 0, 0.1))
    joint("neck_pitch", "neck_yaw_link", "head", (0, 0, 0.05), "0 1 0")
    link("head_top", 0.0)
    joint("head_top_fixed", "head", "head_top", (0, 0, 0.2), "", "fixed")
    for side, y in (("l", 0.2), ("r", -0.2)):
        chain = [
            ("sh_pitch", "0 1 0", (0, y, 0.4), 0.5),
            ("sh_roll", "1 0 0", (0, 0, 0), 0.5),
            ("sh_yaw", "0 0 1", (0, 0, 0), 2.0),
            ("elbow", "0 1 0", (0, 0, -0.3), 1.2),
            ("wr_yaw", "0 0 1", (0, 0, -0.25), 0.2),
            ("wr_pitch", "0 1 0", (0, 0, 0), 0.2),
            ("wr_roll", "1 0 0", (0, 0, 0), 0.4),
        ]
        parent = torso
        for jn, axis, xyz, mass in chain:
            child = f"{side}_{jn}_link"
            link(child, mass, (0, 0, -0.12 if jn in ("sh_yaw", "elbow") else -0.01))
            joint(f"{side}_{jn}", parent, child, xyz, axis)
            parent = child
        link(f"{side}_hand", 0.0)
        joint(f"{side}_hand_fixed", parent, f"{side}_hand", (0, 0, -0.08), "", "fixed")
    body = "\n  ".join(links + joints)
    return f'<robot name="humanoid30">\n  {body}\n</robot>\n'


def _paired_median_ns(
    fa, aa, fb, ab, calls: int, rounds: int, stat=np.median, clock=time.thread_time_ns
) -> tuple[float, float]:
    """Median (or `stat`) per-call times of fa(*aa) and fb(*ab) over `rounds` blocks of `calls`
    calls each, the two alternating block by block (fair under a varying machine load); one
    warm-up block each is excluded. `clock`: this thread's CPU time by default (time the
    scheduler gives other jobs is not counted), time.perf_counter_ns for wall time."""
    out: tuple[list[float], list[float]] = ([], [])
    for rnd in range(rounds + 1):
        for idx, (fn, args) in enumerate(((fa, aa), (fb, ab))):
            t0 = clock()
            for _ in range(calls):
                fn(*args)
            if rnd:
                out[idx].append((clock() - t0) / calls)
    return float(stat(out[0])), float(stat(out[1]))


def _pin_q(pin_model, model, q):
    pq = np.zeros(pin_model.nq)
    for name, value in zip(model.joint_names, q, strict=True):
        jm = pin_model.joints[pin_model.getJointId(name)]
        if jm.nq == 2:  # continuous joints are (cos, sin) in Pinocchio
            pq[jm.idx_q : jm.idx_q + 2] = np.cos(value), np.sin(value)
        else:
            pq[jm.idx_q] = value
    return pq


def _pin_whole_robot(pin, pm, pd, pq, iv):
    """Pinocchio's CoM and Jacobian of the whole robot (root link included), our joint order."""
    jac = np.reshape(pin.jacobianCenterOfMass(pm, pd, pq), (3, -1))[:, iv]
    m, m0 = float(pd.mass[0]), pm.inertias[0].mass
    com = (m * pd.com[0] + m0 * pm.inertias[0].lever) / (m + m0)
    return com, jac * (m / (m + m0))


def _verdict(value: float, target: float, at_most: bool) -> str:
    ok = value <= target if at_most else value >= target
    return f"(target {'<=' if at_most else '>='} {target:g}: {'met' if ok else 'NOT met'})"


def bench_model(label: str, path: str, n_batch: int, calls: int, rounds: int) -> list[str]:
    import warnings

    import pinocchio as pin

    import sesc.algorithms as alg

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", sesc.UrdfWarning)  # TALOS has point masses
        model = sesc.Sesc(sesc.KinematicTree.from_urdf(path))
    data = model.create_data()
    pm = pin.buildModelFromUrdf(path)
    pd = pm.createData()
    rng = np.random.default_rng(0)
    lo = np.where(np.isfinite(model.lower_rad), model.lower_rad, -np.pi)
    hi = np.where(np.isfinite(model.upper_rad), model.upper_rad, np.pi)
    qs = rng.uniform(lo, hi, size=(n_batch, model.nq))
    pqs = np.array([_pin_q(pm, model, q) for q in qs])
    iv = [pm.joints[pm.getJointId(n)].idx_v for n in model.joint_names]

    com_ref, j_ref = _pin_whole_robot(pin, pm, pd, pqs[0], iv)
    c_ours, j_ours = model.com_and_jacobian(qs[0])
    agree = max(np.abs(c_ours - com_ref).max(), np.abs(j_ours - j_ref).max())

    q, pq = qs[0].copy(), pqs[0].copy()
    hot, theirs = _paired_median_ns(
        sesc.com_jacobian, (model, data, q), pin.jacobianCenterOfMass, (pm, pd, pq), calls, rounds
    )
    conv_both, hot_both = _paired_median_ns(
        model.com_and_jacobian, (q,), sesc.com_jacobian, (model, data, q), calls, rounds
    )
    conv_com, hot_com = _paired_median_ns(
        model.com, (q,), sesc.com, (model, data, q), calls, rounds // 2
    )
    conv_jac, hot_jac = _paired_median_ns(
        model.com_jacobian, (q,), sesc.com_jacobian, (model, data, q), calls, rounds // 2
    )

    def two_methods(x):
        model.com(x)
        model.com_jacobian(x)

    two, _ = _paired_median_ns(two_methods, (q,), two_methods, (q,), calls // 2, rounds // 4)

    feet = [n for n in model.frame_names if "sole" in n.lower() or "foot" in n.lower()]
    chest = [n for n in model.frame_names if "chest" in n.lower() or "torso" in n.lower()]
    foot, top = (feet or model.frame_names[-1:])[0], (chest or model.frame_names[:1])[0]
    fid_f, fid_c = model.frame_id(foot), model.frame_id(top)

    def ctrl_set():
        sesc.forward_kinematics(model, data, q)
        sesc.com(model, data, q)
        sesc.com_jacobian(model, data, q)
        sesc.frame_placement(model, data, fid_f)
        sesc.frame_jacobian(model, data, fid_f)
        sesc.frame_placement(model, data, fid_c)

    pin_out = np.empty((n_batch, 3, pm.nv))
    our_out = (np.empty((n_batch, 3)), np.empty((n_batch, 3, model.nq)))

    def pin_loop(batch):
        for i in range(batch.shape[0]):
            pin_out[i] = pin.jacobianCenterOfMass(pm, pd, batch[i])

    def ours_out(batch):
        return sesc.com_and_jacobian_batch(model, batch, out=our_out)

    def ours_one_thread(batch):
        saved, alg.PARALLEL_MIN_BATCH = alg.PARALLEL_MIN_BATCH, 1 << 62
        try:
            return sesc.com_and_jacobian_batch(model, batch, out=our_out)
        finally:
            alg.PARALLEL_MIN_BATCH = saved

    n_small = min(n_batch, 2000)
    big_rounds = max(3, rounds // 10)
    ctrl, _ = _paired_median_ns(ctrl_set, (), ctrl_set, (), calls // 4, rounds // 2)
    wall = time.perf_counter_ns  # the batch splits across the cores: wall time
    our_batch, pin_batch = _paired_median_ns(
        ours_out, (qs,), pin_loop, (pqs[:n_small],), 1, big_rounds, clock=wall
    )
    one, pin_batch1 = _paired_median_ns(
        ours_one_thread, (qs,), pin_loop, (pqs[:n_small],), 1, big_rounds
    )
    our_batch, pin_batch = our_batch / n_batch, pin_batch / n_small
    one, pin_batch1 = one / n_batch, pin_batch1 / n_small
    rows = [
        f"{label}: {model.nq} DOF, {model.nb} bodies, {model.nframes} frames, whole-robot "
        f"max |CoM, J - Pinocchio| = {agree:.1e}",
        f"  convenience  Sesc.com_and_jacobian {conv_both / 1e3:6.2f} us   hot path "
        f"sesc.com_jacobian {hot_both / 1e3:6.2f} us   ratio {conv_both / hot_both:5.2f} "
        + _verdict(conv_both / hot_both, 1.2, True),
        f"               Sesc.com {conv_com / 1e3:6.2f} / sesc.com {hot_com / 1e3:6.2f} us "
        f"= {conv_com / hot_com:4.2f}   Sesc.com_jacobian {conv_jac / 1e3:6.2f} / "
        f"{hot_jac / 1e3:6.2f} us = {conv_jac / hot_jac:4.2f}   Sesc.com + Sesc.com_jacobian "
        f"{two / 1e3:6.2f} us",
        f"  hot path     sesc.com_jacobian {hot / 1e3:6.2f} us   pinocchio "
        f"{theirs / 1e3:6.2f} us   ratio {hot / theirs:5.2f} " + _verdict(hot / theirs, 1.0, True),
        f"  batch {n_batch:<6d} ours {our_batch / 1e3:6.3f} us/q   Python loop over Pinocchio "
        f"{pin_batch / 1e3:6.2f} us/q   speed-up {pin_batch / our_batch:5.1f}x "
        + _verdict(pin_batch / our_batch, 10, False)
        + " (wall time, the cores shared)",
        f"  batch on one thread (CPU time) ours {one / 1e3:6.3f} us/q   Pinocchio loop "
        f"{pin_batch1 / 1e3:6.2f} us/q   speed-up {pin_batch1 / one:5.1f}x",
        f"  controller set (fk, com, J, foot placement + Jacobian, chest placement): "
        f"{ctrl / 1e3:.2f} us  (target < 50)",
    ]
    return rows


def _talos(fetch: bool) -> str | None:
    from sesc import corpus

    try:
        root = corpus.example_robot_data(fetch=fetch)
    except corpus.CorpusUnavailable as exc:
        print(f"(skipping TALOS: {exc}; run with --fetch to fetch the corpus)")
        return None
    return str(root / "talos_data" / "robots" / "talos_reduced.urdf")


def _machine() -> str:
    cpu = "?"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if "model name" in line)
    except (OSError, StopIteration):
        pass
    load = ", ".join(f"{x:.2f}" for x in os.getloadavg())
    return f"{cpu}, {os.cpu_count()} cores, load average {load}"


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__.splitlines()[0], formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  .venv/bin/python bench/bench_sesc.py --fetch\n"
        "  .venv/bin/python bench/bench_sesc.py --quick --only talos",
    )  # fmt: skip
    parser.add_argument("--batch", type=int, default=10000, help="batch size (default 10000)")
    parser.add_argument("--quick", action="store_true", help="fewer repetitions")
    parser.add_argument("--fetch", action="store_true", help="fetch the URDF corpus (TALOS)")
    parser.add_argument(
        "--only", choices=("humanoid30", "hoap3", "talos"), help="benchmark one model only"
    )
    args = parser.parse_args()
    if args.batch < 1:
        parser.error(f"--batch {args.batch}: expected a positive number of configurations")
    calls, rounds = (200, 20) if args.quick else (2000, 60)
    if not os.path.exists(HUMANOID):
        with open(HUMANOID, "w", encoding="utf-8") as fh:
            fh.write(humanoid_urdf())
    models = [("humanoid30", HUMANOID)]
    if os.path.exists(HOAP3):
        models.append(("hoap3", os.path.normpath(HOAP3)))
    else:
        print(f"(skipping HOAP-3: {os.path.normpath(HOAP3)} not found)")
    talos = _talos(args.fetch) if args.only in (None, "talos") else None
    if talos:
        models.append(("talos", talos))
    if args.only:
        models = [m for m in models if m[0] == args.only]
    print(
        f"{_machine()}; medians of {rounds} rounds x {calls} calls, in this thread's CPU time "
        "(the parallel batch in wall time)"
    )
    for label, path in models:
        for row in bench_model(label, path, args.batch, calls, rounds):
            print(row)
    print(f"end: {_machine()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
