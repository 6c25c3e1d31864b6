"""Performance harness: ``python -m bench.perf SECTION [...]``.

Each section times one part of the system and returns a dict of figures (medians, in
ms unless the key says otherwise). The command prints a table per section and, as its
last line, one JSON object with every figure, for scripts and CI logs.

Sections: sim (simulator step, render + motion), estimators (EKF, fixed-lag smoother,
gtsam's pose EKF as reference), render (splatting forward, backward, Fisher), registration
(accuracy and time per step on scripted sequences), mapping (the Gaussian model's update),
step (whole-pipeline steps per second per method), planner (a Mapping Mode plan's parts),
recording (what a Rerun recording adds to a step, at the default's 256 and at 512 px), protocol
(the paper preset's episode per method, projected to the whole preset; long). ``all`` runs every section
but protocol.
"""

from __future__ import annotations

import argparse
import contextlib
import inspect
import json
import math
import os
import pathlib
import platform
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np

from bench import cli
from bench.runner import usable_cores


def _time_steps(world, actions, warmup: int = 5) -> list[float]:
    for a in actions[:warmup]:
        world.step(a)
    out = []
    for a in actions[warmup:]:
        t = time.perf_counter()
        world.step(a)
        out.append((time.perf_counter() - t) * 1e3)
    return out


def bench_sim(steps: int = 120, seed: int = 0) -> dict:
    """Median ms per World.step (agent action, object motion, ray-cast render) at 512 and 256.

    Runs the same seeded random action sequence in three scenes with three objects and
    three motions, so the figure mixes views with and without the object in sight.
    """
    from pz.sim import Action, CameraConfig, MotionConfig, SimConfig, World, camera_pose

    combos = [("apartment", "crate", "bb"), ("loft", "armchair", "cbb"), ("storage", "robot", "sg")]
    rng = np.random.default_rng(seed)
    actions = [Action(a) for a in rng.choice([0, 1, 1, 2, 3], size=steps)]
    rows, figures = [], {}
    for size in (512, 256):
        times, floor = [], []
        for scene, obj, motion in combos:
            w = World(SimConfig(scene=scene, object=obj, motion=MotionConfig(kind=motion),
                                camera=CameraConfig(width=size, height=size)))
            w.reset(seed)
            t = _time_steps(w, actions)
            times += t
            # baseline, same run: Open3D casting the room for every pixel, nothing else
            T = camera_pose(w.agent, w.cfg.camera)
            rays = w.renderer.cast(T, w.T_world_obj).rays.copy()
            for _ in range(10):
                t0 = time.perf_counter()
                w.renderer.cast_room(rays)
                floor.append((time.perf_counter() - t0) * 1e3)
            rows.append((f"{scene}/{obj}/{motion}", size, statistics.median(t), float(np.percentile(t, 90))))
        med = statistics.median(times)
        figures[f"sim_step_ms_{size}"] = round(med, 2)
        figures[f"raycast_room_ms_{size}"] = round(statistics.median(floor), 2)
        figures[f"sim_step_over_raycast_{size}"] = round(med / statistics.median(floor), 2)
        rows.append(("all", size, med, float(np.percentile(times, 90))))
        rows.append(("baseline: room ray cast only", size, statistics.median(floor), float(np.percentile(floor, 90))))
    print(f"{'sim: episode':28s} {'size':>5s} {'median ms':>10s} {'p90 ms':>8s}")
    for name, size, med, p90 in rows:
        print(f"{name:28s} {size:5d} {med:10.2f} {p90:8.2f}")
    return figures


def bench_estimators(steps: int = 600, seed: int = 0) -> dict:
    """Median ms per estimator step (predict + update + gate) on one noisy constant-twist track.

    Also ``predict_ahead(60)`` of the EKF and, as a reference point on the same data, gtsam's
    pose-only ``LieGroupEKFPose3`` driven with the same model (predict + update).
    """
    import gtsam

    from graphs import EstimatorConfig, FixedLagConfig, ModeGate, make_estimator
    from graphs.model import propagate

    rng = np.random.default_rng(seed)
    w = np.array([0.0, 0.0, 0.08, 0.05, 0.0, 0.0])
    T = gtsam.Pose3()
    meas = []
    for _ in range(steps):
        T = propagate(T, w, 1.0)[0]
        meas.append(T.compose(gtsam.Pose3.Expmap(rng.normal(0, 0.03, 6))).matrix())

    def run(est) -> list[float]:
        gate = ModeGate()
        est.initialise(meas[0])
        out = []
        for z in meas[1:]:
            t = time.perf_counter()
            est.predict()
            inn = est.update(z)
            gate.step(est.uncertainty(), inn.nis)
            out.append((time.perf_counter() - t) * 1e3)
        return out[10:]

    ekf = make_estimator(EstimatorConfig(kind="ekf"))
    t_ekf = run(ekf)
    t_fls = run(make_estimator(EstimatorConfig(kind="fixed_lag", fixed_lag=FixedLagConfig(lag_steps=10))))
    t_ahead = []
    for _ in range(50):
        t0 = time.perf_counter()
        ekf.predict_ahead(60)
        t_ahead.append((time.perf_counter() - t0) * 1e3)
    # gtsam's pose-only EKF on the same data, the same model and the same F
    ref = gtsam.LieGroupEKFPose3(gtsam.Pose3(meas[0]), np.eye(6))
    Q6, R = ekf.Q[:6, :6], ekf.R
    t_ref = []
    for z in meas[1:]:
        t0 = time.perf_counter()
        X_next, F = propagate(ref.state(), w, 1.0)
        ref.predict(X_next, F[:6, :6], Q6)
        y = gtsam.Pose3.Logmap(ref.state().between(gtsam.Pose3(z)))
        ref.updateWithVector(np.zeros(6), np.eye(6), y, R, False)
        t_ref.append((time.perf_counter() - t0) * 1e3)
    figures = {
        "ekf_step_ms": round(statistics.median(t_ekf), 4),
        "fixed_lag_step_ms": round(statistics.median(t_fls), 4),
        "ekf_predict_ahead_60_ms": round(statistics.median(t_ahead), 4),
        "gtsam_pose_ekf_step_ms": round(statistics.median(t_ref[10:]), 4),
    }
    figures["ekf_over_gtsam_pose_ekf"] = round(figures["ekf_step_ms"] / figures["gtsam_pose_ekf_step_ms"], 2)
    print(f"{'estimators':44s} {'median ms':>10s} {'p90 ms':>8s}")
    for name, t in (("Lie EKF step (predict+update+gate)", t_ekf), ("fixed-lag smoother step, lag 10", t_fls),
                    ("Lie EKF predict_ahead(60)", t_ahead), ("gtsam LieGroupEKFPose3 step (pose only)", t_ref[10:])):
        print(f"{name:44s} {statistics.median(t):10.4f} {float(np.percentile(t, 90)):8.4f}")
    return figures


def _sphere_object(n: int, seed: int = 0):
    """n isotropic Gaussians on a sphere of radius 0.3 m (SplaTAM-style), overlapping about 3x."""
    from render import Gaussians

    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    radius = 0.3
    sigma = np.sqrt(3.0 * 4 * np.pi * radius**2 / n / np.pi)  # 3 discs of radius sigma per area cell
    return Gaussians(means=radius * d, quats=np.tile([1.0, 0, 0, 0], (n, 1)), log_scales=np.full((n, 1), np.log(sigma)),
                     opacity_logits=rng.normal(1.0, 0.5, n), rgb=rng.uniform(0, 1, (n, 3)))


def bench_render(steps: int = 7, seed: int = 0) -> dict:
    """Median ms of render, backward (reusing the forward pass) and Fisher for 20k and 100k
    Gaussians covering about 10 % of a 256x256 and a 512x512 image (90 deg field of view)."""
    from render import Camera, fisher, render, render_backward
    from render import kernels as kn

    figures, rows = {}, []
    for n, tag in ((20_000, "20k"), (100_000, "100k")):
        g = _sphere_object(n, seed)
        for size in (256, 512):
            f = size / 2.0
            K = np.array([[f, 0, (size - 1) / 2], [0, f, (size - 1) / 2], [0, 0, 1]])
            # the sphere's disc covers 10 % of the image: radius_px = f r / d = sqrt(0.1 / pi) size
            dist = f * 0.3 / (np.sqrt(0.1 / np.pi) * size)
            T = np.eye(4)
            T[2, 3] = dist
            cam = Camera(K=K, T_cam_world=T, width=size, height=size)
            res = render(g, cam)
            coverage = float((res.alpha > 0.5).mean())
            # the workload, to compare with other scenes: (tile, Gaussian) pairs per covered
            # pixel and the footprints' median half-side
            frame = res.frame[0]
            pairs = len(frame.tile_pair) / max(1, int((res.alpha > 0.5).sum()))
            figures[f"render_pairs_per_pixel_{tag}_{size}"] = round(pairs, 1)
            radius = float(np.median(frame.proj[frame.order, kn.R_RAD]))
            figures[f"render_footprint_px_{tag}_{size}"] = radius
            rng = np.random.default_rng(seed)
            d_rgb = rng.normal(size=(size, size, 3)).astype(np.float32)
            d_depth = rng.normal(size=(size, size)).astype(np.float32)
            d_alpha = rng.normal(size=(size, size)).astype(np.float32)
            render_backward(g, cam, d_rgb, d_depth, d_alpha, forward=res)
            fisher(g, cam)
            t_f, t_b, t_h = [], [], []
            for _ in range(steps):
                t0 = time.perf_counter()
                res = render(g, cam)
                t1 = time.perf_counter()
                render_backward(g, cam, d_rgb, d_depth, d_alpha, forward=res)
                t2 = time.perf_counter()
                fisher(g, cam)
                t3 = time.perf_counter()
                t_f.append((t1 - t0) * 1e3)
                t_b.append((t2 - t1) * 1e3)
                t_h.append((t3 - t2) * 1e3)
            for kind, t in (("fwd", t_f), ("bwd", t_b), ("fisher", t_h)):
                figures[f"render_{kind}_ms_{tag}_{size}"] = round(statistics.median(t), 2)
            rows.append((tag, size, coverage, pairs, radius, statistics.median(t_f), statistics.median(t_b),
                         statistics.median(t_h)))
            for kind in ("bwd", "fisher"):  # machine-independent: each pass against the forward
                figures[f"render_{kind}_over_fwd_{tag}_{size}"] = round(
                    figures[f"render_{kind}_ms_{tag}_{size}"] / figures[f"render_fwd_ms_{tag}_{size}"], 2)
    print(f"{'render':8s} {'size':>5s} {'coverage':>9s} {'pairs/px':>9s} {'radius':>7s} {'fwd ms':>8s} {'bwd ms':>8s} "
          f"{'fisher ms':>10s}")
    for tag, size, cov, pairs, radius, a, b, c in rows:
        print(f"{tag:8s} {size:5d} {cov:9.3f} {pairs:9.1f} {radius:7.0f} {a:8.2f} {b:8.2f} {c:10.2f}")
    cold, warm = _compile_times()
    figures["render_compile_cold_s"], figures["render_compile_warm_s"] = cold, warm
    print(f"compile: {cold:.2f} s with an empty kernel cache, {warm:.2f} s with it filled "
          "(first render, backward and Fisher, anisotropic then isotropic; imports excluded)")
    return figures


_COMPILE_PROBE = """
import json, time
import numpy as np
from render import Camera, Gaussians, fisher, render, render_backward
from render.backend import ensure_init
t0 = time.perf_counter()
ensure_init()
rng = np.random.default_rng(0)
cam = Camera(np.array([[40.0, 0, 31.5], [0, 40.0, 31.5], [0, 0, 1]]), np.eye(4), 64, 64)
for iso in (False, True):
    g = Gaussians(means=rng.normal(0, 0.3, (50, 3)) + [0, 0, 2.5], quats=rng.normal(0, 1, (50, 4)),
                  log_scales=np.log(rng.uniform(0.05, 0.2, (50, 1 if iso else 3))),
                  opacity_logits=rng.normal(0, 1, 50), rgb=rng.uniform(0, 1, (50, 3)))
    r = render(g, cam)
    render_backward(g, cam, np.ones((64, 64, 3)), np.ones((64, 64)), np.ones((64, 64)), forward=r)
    fisher(g, cam)
print(json.dumps(time.perf_counter() - t0))
"""


def _compile_times() -> tuple[float, float]:
    """Seconds from Taichi's start to the first render, backward and Fisher done, in a fresh
    process with an empty kernel cache, then again with the cache it filled."""
    import os
    import subprocess
    import tempfile

    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, PZ_TAICHI_CACHE=cache)
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        out = []
        for _ in range(2):
            res = subprocess.run([sys.executable, "-c", _COMPILE_PROBE], env=env, cwd=root, capture_output=True,
                                 text=True, check=True)
            out.append(round(float(res.stdout.strip().splitlines()[-1]), 2))
    return out[0], out[1]


def _pct(xs, q: float) -> float:
    return float(np.percentile(xs, q)) if len(xs) else math.nan


def _med(xs) -> float:
    xs = [x for x in xs if x == x]
    return float(statistics.median(xs)) if xs else float("nan")


def registration_setups(which: str = "default") -> dict:
    """Registration set-ups by label: ``default`` (the configured one; an older registration is an
    older commit's, ``--before``), ``fine`` (both refinements, coarse stage as fallback), ``all``
    (also the coarse stage at every step)."""
    from pz.registration import COARSE, FINE, CoarseConfig, RefineConfig, RegistrationConfig

    if which == "default":
        c = RegistrationConfig()
        return {f"{c.coarse.method}+{c.refine.method}/{c.coarse.when}": c}
    whens = ("fallback",) if which == "fine" else ("fallback", "always")
    return {f"{c}+{f}/{w}": RegistrationConfig(coarse=CoarseConfig(method=c, when=w), refine=RefineConfig(method=f))
            for w in whens for c in COARSE for f in FINE}


LOST_EVERY, LOST_GAP = 20, 10  # registration: a lost frame every 20 steps, its track cut 10 steps before


def _registration_sequence(obj: str, motion: str, setups: str, steps: int, seed: int, meas_var, progress=None):
    """One scripted sequence for :func:`bench_registration`; a module-level function so a worker process can run it."""
    from bench.capture import run_sequence
    from pz.registration import COARSE, CoarseConfig, RegistrationConfig

    probes = {c: RegistrationConfig(coarse=CoarseConfig(method=c)) for c in COARSE}
    res, pr = run_sequence("apartment", obj, motion, registration_setups(setups), steps, seed, probes=probes,
                           meas_var=meas_var, lost_every=LOST_EVERY, gap=LOST_GAP, progress=progress)
    return obj, motion, res, pr


def bench_registration(steps: int = 300, seed: int = 0, setups: str = "default", objects=None, motions=None,
                       out: str | None = None, meas_var: float | None = None, workers: int = 1,
                       before: str | None = None) -> dict:
    """Registration error and time per step on every built-in object and motion (scene
    ``apartment``, 512x512, a scripted agent keeping the object in view, the EKF's prediction as
    the initial guess), and how often each coarse stage registers a frame right with no guess.

    With ``workers`` > 1 the sequences run in that many processes; every set-up still registers the
    same frames in the same process, so the times per frame side by side stay comparable. With
    ``before`` (a commit), that commit's ``bench.perf registration`` runs the same sequences in a
    worktree at the same time (one process each side), and its figures come back beside these with
    their ratios."""
    if before:
        with worktree(before) as tree:
            import subprocess

            cmd = [sys.executable, "-m", "bench.perf", "registration", "--steps", str(steps)]
            cmd += [*(["--objects", ",".join(objects)] if objects else []),
                    *(["--motions", ",".join(motions)] if motions else []),
                    *(["--meas-var", str(meas_var)] if meas_var is not None else [])]
            proc = subprocess.Popen(cmd, cwd=tree, env=_tree_env(tree), stdout=subprocess.PIPE,
                                    stderr=subprocess.DEVNULL, text=True)
            now = bench_registration(steps, seed, setups, objects, motions, out, meas_var, 1)
            text, _ = proc.communicate()
            if proc.returncode != 0:
                raise RuntimeError(f"bench.perf registration at {before} failed (exit {proc.returncode})")
        old = json.loads(text.strip().splitlines()[-1])
        figs = dict(now)
        print(f"before ({before}) / now:")
        for k, v in old.items():
            if isinstance(v, (int, float)) and k.startswith("registration_"):
                figs[f"before_{k}"] = v
                if isinstance(now.get(k), (int, float)) and v:
                    figs[f"{k}_over_before"] = round(now[k] / v, 4)
                    print(f"  {k:34s} {v:10.3f} {now[k]:10.3f}  x{now[k] / v:.3f}")
        return figs
    from tqdm import tqdm

    from pz.registration import COARSE
    from pz.sim import MOTIONS, OBJECTS

    objects = list(objects or sorted(OBJECTS))
    motions = list(motions or MOTIONS)
    cfgs = registration_setups(setups)
    per_seq, agg, probe_agg = [], {k: [] for k in cfgs}, {k: [] for k in (*COARSE, "lost")}
    jobs = [(obj, motion) for obj in objects for motion in motions]
    if workers <= 1:
        bar = tqdm(total=len(jobs) * steps, desc="registration", unit="step")
        done = [_registration_sequence(o, m, setups, steps, seed, meas_var, progress=lambda: bar.update())
                for o, m in jobs]
    else:
        import multiprocessing
        import os
        from concurrent.futures import ProcessPoolExecutor, as_completed

        from bench.runner import die_with_parent

        bar = tqdm(total=len(jobs), desc=f"registration ({workers} processes)", unit="sequence")
        ctx = multiprocessing.get_context("spawn")  # open3d, taichi and gtsam do not survive a fork
        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
            futures = [pool.submit(_registration_sequence, o, m, setups, steps, seed, meas_var) for o, m in jobs]
            for f in as_completed(futures):
                f.result()
                bar.update()
        order = {j: i for i, j in enumerate(jobs)}
        done = sorted((f.result() for f in futures), key=lambda d: order[(d[0], d[1])])
    bar.close()
    for obj, motion, res, pr in done:
        for k, r in res.items():
            agg[k].append(r)
            per_seq.append((k, obj, motion, r))
        for k, p in pr.items():
            probe_agg[k].append(p)
    print(f"{'registration: set-up':38s} {'seq':>12s} {'meas':>5s} {'fail':>5s} {'med deg':>8s} {'med mm':>7s} "
          f"{'drift deg':>9s} {'drift mm':>8s} {'at':>4s} {'p99 mm':>7s} {'ms':>6s} {'rechk':>5s}")
    for k, obj, motion, r in per_seq:
        print(f"{k:38s} {obj + '/' + motion:>12s} {r.measured:5d} {r.failed:5d} {_med(r.rot_err_deg):8.3f} "
              f"{_med(r.trans_err_mm):7.2f} {r.drift_deg:9.3f} {r.drift_mm:8.2f} {r.drift_step:4d} "
              f"{_pct(r.trans_err_mm, 99):7.1f} {_med(r.ms):6.1f} {r.rechecked:5d}")
    figures, summary = {}, {}
    for k, rs in agg.items():
        rot = [e for r in rs for e in r.rot_err_deg]
        tr = [e for r in rs for e in r.trans_err_mm]
        s = {
            "registration_ms": _med([t for r in rs for t in r.ms]),
            "registration_rot_err_deg": _med(rot),
            "registration_trans_err_mm": _med(tr),
            "registration_drift_deg_300": max(r.drift_deg for r in rs),
            "registration_drift_mm_300": max(r.drift_mm for r in rs),
            "worst_sequence_median_deg": max(_med(r.rot_err_deg) for r in rs),
            "worst_sequence_median_mm": max(_med(r.trans_err_mm) for r in rs),
            "failed_share": sum(r.failed for r in rs) / max(1, sum(r.failed + r.measured for r in rs)),
            **{f"refused_{why}": sum(r.refusals.get(why, 0) for r in rs)
               for why in sorted({w for r in rs for w in r.refusals})},
            "coarse_ms": _med([t for r in rs for t in r.coarse_ms]),
            "fine_ms": _med([t for r in rs for t in r.fine_ms]),
            "prepare_ms": _med([t for r in rs for t in r.prepare_ms]),
            "mapper_ms": _med([t for r in rs for t in r.mapper_ms]),
            "target_rebuild_ms_mean": float(np.mean([t for r in rs for t in r.target_ms] or [np.nan])),
        }
        summary[k] = {n: round(v, 4) for n, v in s.items()}
    lost = probe_agg.pop("lost")
    tries = sum(p.tries for p in lost)
    summary["lost"] = {
        "gap": LOST_GAP,
        "tries": tries,
        "right": sum(p.right for p in lost),
        "wrong": sum(p.wrong for p in lost),
        "refused": sum(p.refused for p in lost),
        "refusals": {w: sum(p.refusals.get(w, 0) for p in lost) for w in sorted({w for p in lost for w in p.refusals})},
        "ms": round(_med([t for p in lost for t in p.ms]), 1),
    }
    for k, ps in probe_agg.items():
        tries = sum(p.tries for p in ps)
        summary[f"probe:{k}"] = {
            "tries": tries,
            "right": sum(p.right for p in ps),
            "wrong": sum(p.wrong for p in ps),
            "refused": sum(p.refused for p in ps),
            "ms": round(_med([t for p in ps for t in p.ms]), 1),
        }
    print(json.dumps(summary, indent=1))
    first = next(iter(summary))
    figures.update({n: v for n, v in summary[first].items() if n.startswith("registration_")})
    figures["registration_tracked_ms"] = summary[first]["registration_ms"]
    figures["registration_lost_ms"] = summary["lost"]["ms"]
    figures["registration_lost_right_share"] = round(summary["lost"]["right"] / max(1, summary["lost"]["tries"]), 4)
    figures["registration_lost_wrong"] = summary["lost"]["wrong"]
    figures["registration_drift_note"] = "max over sequences of the error at the last measured step"
    if out:
        import pathlib

        pathlib.Path(out).parent.mkdir(parents=True, exist_ok=True)
        _plot_registration_errors(str(pathlib.Path(out).with_suffix(".png")), per_seq)
        pathlib.Path(out).write_text(
            json.dumps(
                {
                    "summary": summary,
                    "sequences": [
                        {
                            "setup": k,
                            "object": o,
                            "motion": m,
                            **{
                                f: getattr(r, f)
                                for f in (
                                    "measured",
                                    "failed",
                                    "undetected",
                                    "drift_deg",
                                    "drift_mm",
                                    "drift_step",
                                    "rechecked",
                                )
                            },
                            "p99_mm": _pct(r.trans_err_mm, 99),
                            "max_mm": max(r.trans_err_mm, default=math.nan),
                            "median_deg": _med(r.rot_err_deg),
                            "median_mm": _med(r.trans_err_mm),
                            "median_ms": _med(r.ms),
                        }
                        for k, o, m, r in per_seq
                    ],
                },
                indent=1,
            )
        )
    return figures


def _plot_registration_errors(path: str, per_seq) -> None:
    """Per-step error against ground truth, one panel per sequence (rows: objects, columns:
    motions), translation in mm on a log scale with the 5 mm target, rotation on a twin axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    objects = sorted({o for _, o, _, _ in per_seq})
    motions = list(dict.fromkeys(m for _, _, m, _ in per_seq))
    fig, axes = plt.subplots(len(objects), len(motions), figsize=(3.2 * len(motions), 2.2 * len(objects)),
                             squeeze=False, sharex=True)
    for label, o, m, r in per_seq:
        ax = axes[objects.index(o)][motions.index(m)]
        ax.semilogy(r.steps, np.maximum(r.trans_err_mm, 1e-3), lw=0.8, label=f"{label} mm")
        ax.axhline(5.0, color="k", ls="--", lw=0.6)
        ax.set_title(f"{o} / {m}", fontsize=8)
        ax.tick_params(labelsize=7)
        tw = ax.twinx()
        tw.plot(r.steps, r.rot_err_deg, lw=0.6, color="tab:red", alpha=0.6)
        tw.tick_params(labelsize=7, colors="tab:red")
    axes[0][0].set_ylabel("translation error, mm", fontsize=7)
    axes[-1][0].set_xlabel("step", fontsize=7)
    fig.suptitle("registration error per step (blue: mm, log; red: deg; dashed: 5 mm)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def bench_mapping(steps: int = 60, seed: int = 0, objects=None, motions=None, out: str | None = None,
                  meas_var: float | None = None) -> dict:
    """The Gaussian model's update per registered step at 512x512 with its parts, and its
    quality: PSNR inside the mask and silhouette IoU on held-out frames (every 10th, never
    mapped), on followed sequences (Forward & Backward for every object, every motion for the
    crate); then the coverage of P after a scripted orbit of each standing object."""
    from tqdm import tqdm

    from bench.capture import run_mapping, run_orbit
    from pz.sim import MOTIONS, OBJECTS

    objects = list(objects or sorted(OBJECTS))
    motions = list(motions or MOTIONS)
    runs = [(o, "fb") for o in objects] + [(objects[0], m) for m in motions if m != "fb"]
    bar = tqdm(total=len(runs) * steps, desc="mapping", unit="step")
    results = [run_mapping("apartment", o, m, steps, seed=seed, out=out, meas_var=meas_var,
                           progress=lambda: bar.update()) for o, m in runs]
    bar.close()
    print(f"{'mapping: sequence':22s} {'gaussians':>9s} {'PSNR dB':>8s} {'IoU':>6s} {'ms/step':>8s}  parts (median ms)")
    for r in results:
        parts = " ".join(f"{k} {_med(v):.0f}" for k, v in r.parts_ms.items())
        print(f"{r.object + '/' + r.motion:22s} {r.gaussians:9d} {_med(r.psnr_db):8.2f} {_med(r.iou):6.3f} "
              f"{_med(r.model_ms):8.1f}  {parts}")
    orbits = []
    bar = tqdm(total=len(objects), desc="orbits", unit="object")
    for o in objects:
        orbits.append(run_orbit("loft", o, seed=seed, out=out, meas_var=meas_var))
        bar.update()
    bar.close()
    print(f"{'orbit of a standing object':28s} {'coverage %':>10s} {'compl. cm':>9s} {'steps':>6s} {'meas':>5s} "
          f"{'fail':>5s} {'med deg':>8s} {'med mm':>7s}")
    for r in orbits:
        print(f"{r.object:28s} {r.coverage_pct:10.2f} {r.completeness_cm:9.3f} {r.steps:6d} {r.measured:5d} "
              f"{r.failed:5d} {_med(r.rot_err_deg):8.3f} {_med(r.trans_err_mm):7.2f}")
    parts = {}
    for r in results:
        for k, v in r.parts_ms.items():
            parts.setdefault(k, []).extend(v)
    figures = {"mapping_ms_512": round(_med([t for r in results for t in r.model_ms]), 1),
               **{f"mapping_{k}_ms_512": round(_med(v), 1) for k, v in parts.items()},
               "mapping_psnr_db_min": round(min(_med(r.psnr_db) for r in results), 2),
               "mapping_iou_min": round(min(_med(r.iou) for r in results), 3),
               "orbit_coverage_pct_min": round(min(r.coverage_pct for r in orbits), 2)}
    return figures


_EPISODES: dict = {}


def _episode_512(method: str, steps: int, scene: str = "apartment", obj: str = "robot", motion: str = "bb",
                 seed: int = 0):
    """One episode of ``method`` from ``seed`` on the paper preset's set-up (512x512, P at 5 mm,
    the Gaussian model on) with this project's registration (the one to speed up), memoised so
    that the step and planner sections share it: (result, policy, wall s)."""
    key = (method, steps, scene, obj, motion, seed)
    if key not in _EPISODES:
        from bench.config import build
        from bench.presets import PAPER
        from pz.episode import run_episode
        from pz.policies import make_policy
        from pz.sim import World

        p = build({"episode": {"steps": steps}, "mapper": {"registration": {"kind": "guided"}}}, PAPER)
        world = World(p.sim_config(scene, obj, motion))
        pol = make_policy(method, **p.policy_configs(method))
        t = time.perf_counter()
        r = run_episode(world, pol, seed, p.episode, p.pipeline_config(method))
        _EPISODES[key] = (r, pol, time.perf_counter() - t)
    return _EPISODES[key]


def bench_step(steps: int = 100, seed: int = 0) -> dict:
    """Whole-pipeline steps per second per method at 512x512, the simulator's render apart:
    one episode each (scene apartment, robot, BB), median over its steps. The pipeline is what
    the agent runs (mapper, estimator, policy); the benchmark's scoring of the reconstruction
    against ground truth is reported beside it, not in it."""
    figures = {}
    print(f"{'method':10s} {'steps/s':>8s} {'pipeline ms':>12s} {'mean ms':>8s} {'measured':>9s} {'sim ms':>8s} "
          f"{'scoring':>8s} {'mapper':>8s} {'policy':>8s} {'modes':>12s}")
    for m in ("rw", "to", "ris", "paparazzo"):
        r, _, _ = _episode_512(m, steps, seed=seed)
        t = r.times_ms
        pipeline = (t["mapper"] + t["estimator"] + t["policy"])[1:]  # step 0 starts the object frame
        med = _med(pipeline)
        # the median over steps that registered a frame: a step that does not see the object is cheap
        measured = pipeline[r.registered[1:]]
        med_measured = _med(measured) if len(measured) else math.nan
        modes = f"{r.modes.count('mapping')} mapping"
        print(f"{m:10s} {1e3 / med:8.2f} {med:12.1f} {float(np.mean(pipeline)):8.1f} {med_measured:9.1f} "
              f"{_med(t['sim']):8.1f} {_med(t['scoring']):8.1f} {_med(t['mapper']):8.1f} {_med(t['policy']):8.1f} "
              f"{modes:>12s}")
        figures[f"{m}_steps_per_s_512"] = round(1e3 / med, 2)
        figures[f"{m}_pipeline_ms_512"] = round(med, 1)
        figures[f"{m}_pipeline_mean_ms_512"] = round(float(np.mean(pipeline)), 1)
        figures[f"{m}_pipeline_measured_ms_512"] = round(med_measured, 1)
        figures[f"{m}_sim_ms_512"] = round(_med(t["sim"]), 1)
        figures[f"{m}_scoring_ms_512"] = round(_med(t["scoring"]), 1)
    return figures


def bench_planner(steps: int = 100, seed: int = 0) -> dict:
    """A Mapping Mode plan's time, broken down, over the plans of a Paparazzo episode at 512x512."""
    r, pol, _ = _episode_512("paparazzo", steps, seed=seed)
    figures = {}
    if not pol.plan_ms:
        print("no plan was made: the gate never entered Mapping Mode")
        return {"planner_ms": math.nan}
    print(f"{len(pol.plan_ms)} plans over {steps} steps ({r.modes.count('mapping')} in Mapping Mode)")
    for part in ("total", "eig", "field", "score", "ompl", "map"):
        v = [p[part] for p in pol.plan_ms]
        print(f"  {part:6s} median {_med(v):8.1f} ms   max {max(v):8.1f} ms")
        figures["planner_ms" if part == "total" else f"planner_{part}_ms"] = round(_med(v), 1)
    return figures


# One episode at the paper preset's settings, timed by part; passed to ``python -c`` so that the
# same text runs against this checkout and against an older commit's worktree (it uses only
# APIs both have: bench.presets.resolve, run_episode's watch hook, MapperStep.times).
_PROTOCOL_EPISODE = r"""
import json, sys, time
import numpy as np
from bench.presets import resolve
from pz.episode import run_episode
from pz.policies import make_policy
from pz.sim import World

method, scene, obj, motion, steps = sys.argv[1], sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5])
cfg = resolve("paper", None, [f"episode.steps={steps}"])
world = World(cfg.sim_config(scene, obj, motion))
split = {"registration": [], "model": []}

def watch(k, step, pipe):
    t = step.frame.times
    split["registration"].append(t.detect_ms + t.target_ms + t.register_ms + t.merge_ms)
    split["model"].append(t.model_ms)

t0 = time.perf_counter()
r = run_episode(world, make_policy(method, **cfg.policy_configs(method)), cfg.seed, cfg.episode,
                cfg.pipeline_config(method), watch=watch)
wall = time.perf_counter() - t0
t = r.times_ms
out = {"sim": t["sim"], "scoring": t["scoring"], "registration": np.array(split["registration"]),
       "model": np.array(split["model"]), "estimator": t["estimator"], "policy": t["policy"]}
print(json.dumps({"steps": len(r.curve), "wall_s": wall, "coverage": r.coverage, "auc": r.auc,
                  "mean_ms": {k: float(np.mean(v)) for k, v in out.items()},
                  "median_step_ms": float(np.median(sum(out.values())))}))
"""

@contextlib.contextmanager
def worktree(commit: str | None):
    """The repository at ``commit`` in a scratch git worktree (its path; None without a commit), removed after."""
    if not commit:
        yield None
        return
    import subprocess
    import tempfile

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    tree = os.path.join(tempfile.mkdtemp(prefix="pz-before-"), "tree")
    subprocess.run(["git", "-C", root, "worktree", "add", "--detach", tree, commit], check=True, capture_output=True)
    try:
        yield tree
    finally:
        subprocess.run(["git", "-C", root, "worktree", "remove", "--force", tree], capture_output=True)


def _tree_env(tree: str) -> dict:
    """The environment that runs ``tree``'s code with one thread per process."""
    env = {**os.environ, **{v: "1" for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
                                              "PZ_TAICHI_THREADS")}}
    return {**env, "PYTHONPATH": os.pathsep.join([tree, env.get("PYTHONPATH", "")])}


PROTOCOL_PARTS = ("sim", "scoring", "registration", "model", "estimator", "policy")
PAPER_STEPS = 500


def bench_protocol(steps: int = PAPER_STEPS, before: str | None = None, episode: str = "apartment,robot,bb") -> dict:
    """One episode per method at the paper preset's settings (512 px, one thread each, two at a
    time as two workers run them), mean ms per step by part, steps per second, and the paper
    preset's projected wall time with 2 workers and on 64 and 256 cores; with ``before`` (a
    commit), the same episodes of that commit's code in a worktree, run beside these in the same
    invocation, and every figure as a ratio against it."""
    import subprocess

    from tqdm import tqdm

    from bench.scaling import PAPER_EPISODES

    scene, obj, motion = episode.split(",")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with worktree(before) as old:
        trees = {"now": root, **({"before": old} if old else {})}
        jobs = [(label, m) for m in ("rw", "to", "ris", "paparazzo") for label in trees]
        results: dict = {label: {} for label in trees}
        with tqdm(total=len(jobs), desc=f"protocol ({steps} steps)", unit="episode") as bar:
            for i in range(0, len(jobs), 2):  # two at a time, as two workers run them; the pair shares the machine
                procs = [(label, m, subprocess.Popen(
                    [sys.executable, "-c", _PROTOCOL_EPISODE, m, scene, obj, motion, str(steps)], cwd=trees[label],
                    env=_tree_env(trees[label]), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True))
                    for label, m in jobs[i:i + 2]]
                for label, m, proc in procs:
                    out, err = proc.communicate()
                    if proc.returncode != 0:
                        raise RuntimeError(f"protocol episode {m} ({label}) failed: {err[-1500:]}")
                    results[label][m] = json.loads(out.strip().splitlines()[-1])
                    bar.update()

    def figures_of(res: dict) -> dict:
        f = {}
        for m, r in res.items():
            mean = sum(r["mean_ms"].values())
            f[f"{m}_mean_step_ms_512"] = mean
            f[f"{m}_steps_per_s_512"] = 1e3 / mean
            f[f"{m}_episode_s"] = mean * PAPER_STEPS / 1e3
            for part in PROTOCOL_PARTS:
                f[f"{m}_{part}_ms"] = r["mean_ms"][part]
            f[f"{m}_coverage"], f[f"{m}_auc"] = r["coverage"], r["auc"]  # the same episode, where they match
        core_h = PAPER_EPISODES * sum(f[f"{m}_episode_s"] for m in res) / 3600.0
        f["protocol_core_hours"] = core_h
        for cores in (2, 64, 256):
            f[f"protocol_projected_hours_{cores}_{'workers' if cores == 2 else 'cores'}"] = core_h / cores
        return f

    figs = {label: figures_of(res) for label, res in results.items()}
    now = figs["now"]
    src = f" (projected from {steps} steps per episode)" if steps != PAPER_STEPS else ""
    print(f"paper preset, {scene} / {obj} / {motion}, 512 px, one thread per episode, two at a time{src}")
    head = (f"{'method':10s} {'mean ms':>8s} {'steps/s':>8s} " + " ".join(f"{p:>12s}" for p in PROTOCOL_PARTS)
            + f" {'cov %':>7s} {'AUC':>6s}")
    for label in figs:
        print(f"{label}:\n{head}")
        for m in results[label]:
            f = figs[label]
            print(f"{m:10s} {f[f'{m}_mean_step_ms_512']:8.1f} {f[f'{m}_steps_per_s_512']:8.2f} "
                  + " ".join(f"{f[f'{m}_{p}_ms']:12.1f}" for p in PROTOCOL_PARTS)
                  + f" {f[f'{m}_coverage']:7.2f} {f[f'{m}_auc']:6.3f}")
        print(f"projected: {f['protocol_projected_hours_2_workers']:.1f} h with 2 workers, "
              f"{f['protocol_projected_hours_64_cores']:.2f} h on 64 cores, "
              f"{f['protocol_projected_hours_256_cores']:.2f} h on 256 (ideal scaling, start-up not counted)")
    out = {k: round(v, 3) for k, v in now.items()}
    out["protocol_steps"] = steps
    if "before" in figs:
        old = figs["before"]
        out["protocol_speedup_vs_before"] = round(old["protocol_core_hours"] / now["protocol_core_hours"], 3)
        for k in now:
            if k.endswith("_ms") or k.endswith("_ms_512") or k.endswith("_s"):
                out[f"{k}_ratio_vs_before"] = round(old[k] / now[k], 3) if now[k] else None
        out["before_commit"] = before
        out["before_projected_hours_2_workers"] = round(old["protocol_projected_hours_2_workers"], 3)
        print(f"speed-up against {before}: {out['protocol_speedup_vs_before']:.2f}x (projected core-hours, same run)")
    out["paparazzo_mean_step_ms_512"] = round(now["paparazzo_mean_step_ms_512"], 1)
    return out


class _Timed:
    """An observer's time per step, for the recording's cost."""

    def __init__(self, inner):
        self.inner, self.ms = inner, []

    def start(self, world, policy):
        self.inner.start(world, policy)

    def step(self, view):
        t = time.perf_counter()
        self.inner.step(view)
        self.ms.append(1e3 * (time.perf_counter() - t))

    def end(self, result):
        t = time.perf_counter()
        self.inner.end(result)
        self.ms[-1] += 1e3 * (time.perf_counter() - t)


def bench_recording(steps: int = 60, seed: int = 0, episode: str = "corridor,armchair,bb") -> dict:
    """What a Rerun recording costs: one Paparazzo episode of the default preset at its own size
    (256 px) and at 512 px, run without a recording and then with one (the same episode: the numbers are checked
    equal); the pipeline's median ms per step, the recorder's, their ratio, and the file's size."""
    import tempfile

    from bench.config import build
    from bench.presets import preset_config
    from bench.runner import Task
    from bench.runner import episode as run_one
    from bench.store import EpisodeKey
    from viz.recording import RerunRecorder

    scene, obj, motion = episode.split(",")
    figures = {}
    print(f"{'size':>5s} {'step ms':>8s} {'recording ms':>13s} {'ratio':>6s} {'MB':>6s}  (MB: the file, {steps} steps, "
          f"Paparazzo, {scene} / {obj} / {motion})")
    default = preset_config("default")
    for size in (default.sim.camera.width, 512):
        p = build({"episode": {"steps": steps}, "sim": {"camera": {"width": size, "height": size}}}, default)
        key = EpisodeKey(method="paparazzo", scene=scene, object=obj, motion=motion, run=0,
                         config_hash=p.config_hash("paparazzo"))
        plain, _, _ = run_one(p, Task(key=key, seed=seed))
        with tempfile.TemporaryDirectory() as d:
            rec = _Timed(RerunRecorder(pathlib.Path(d) / "ep.rrd", name="perf"))
            recorded, _, _ = run_one(p, Task(key=key, seed=seed), observers=[rec])
            rec.inner.close()
            mb = (pathlib.Path(d) / "ep.rrd").stat().st_size / 2**20
        same = {k: v for k, v in plain.summary().items() if k != "ms_per_step"} == \
            {k: v for k, v in recorded.summary().items() if k != "ms_per_step"}
        if not same:
            raise RuntimeError("the recorded episode differs from the plain one")
        step = _med(sum(recorded.times_ms[k] for k in recorded.times_ms))
        plain_step = _med(sum(plain.times_ms[k] for k in plain.times_ms))
        med = _med(rec.ms)
        print(f"{size:5d} {plain_step:8.1f} {med:13.1f} {(plain_step + med) / plain_step:6.2f} {mb:6.1f}")
        figures[f"recording_ms_per_step_{size}"] = round(med, 1)
        figures[f"recording_step_ms_{size}"] = round(plain_step, 1)
        figures[f"recording_step_ms_recorded_run_{size}"] = round(step, 1)
        figures[f"recording_ratio_{size}"] = round((plain_step + med) / plain_step, 3)
        figures[f"recording_mb_per_100_steps_{size}"] = round(100 * mb / steps, 2)
    return figures


SECTIONS: dict[str, Callable[..., dict]] = {"sim": bench_sim, "estimators": bench_estimators, "render": bench_render,
                                            "registration": bench_registration, "mapping": bench_mapping,
                                            "step": bench_step, "planner": bench_planner, "protocol": bench_protocol,
                                            "recording": bench_recording}


def _main(argv) -> int:
    p = argparse.ArgumentParser(
        prog="python -m bench.perf", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("sections", nargs="+", choices=[*SECTIONS, "all"], help="what to time")
    p.add_argument("--steps", type=int, default=None, help="timed steps per run (default: each section's own)")
    p.add_argument("--seed", type=int, default=None, help="the episodes' and sequences' seed (default: each section's "
                                                          "own, 0); protocol takes none")
    p.add_argument(
        "--setups",
        choices=("default", "fine", "all"),
        default="default",
        help="registration: the configured set-up only, both refinements, or also the coarse stage every step",
    )
    p.add_argument("--objects", default=None, help="registration, mapping: comma-separated objects (default: all)")
    p.add_argument("--motions", default=None, help="registration, mapping: comma-separated motions (default: all)")
    p.add_argument(
        "--out",
        default=None,
        help="registration: a JSON file for per-sequence figures; mapping: a folder for pictures and exports",
    )
    p.add_argument("--workers", type=int, default=1,
                   help="registration: sequences run in this many processes (default 1; times per frame stay "
                        "side by side within each process)")
    p.add_argument("--before", metavar="COMMIT", default=None,
                   help="protocol, registration: also run the same episodes (sequences) with this commit's code "
                        "(a git worktree), side by side, and give every figure as a ratio against it")
    p.add_argument("--meas-var", type=float, default=None,
                   help="registration, mapping: the guiding EKF's measurement variance R per axis "
                        "(default: the paper's, 1e-3)")
    args = p.parse_args(argv)
    if args.workers < 1:
        raise cli.ConfigError(f"--workers must be at least 1, got {args.workers}")
    args.workers = cli.local_workers(args)
    names = [n for n in SECTIONS if n != "protocol"] if "all" in args.sections else args.sections
    figures = {}
    for name in names:
        kwargs = {} if args.steps is None else {"steps": args.steps}
        if args.seed is not None and "seed" in inspect.signature(SECTIONS[name]).parameters:
            kwargs["seed"] = args.seed
        if name in ("registration", "mapping"):
            kwargs.update(out=args.out, objects=args.objects.split(",") if args.objects else None,
                          motions=args.motions.split(",") if args.motions else None, meas_var=args.meas_var)
        if name == "registration":
            kwargs.update(setups=args.setups, workers=args.workers, before=args.before)
        if name == "protocol":
            kwargs.update(before=args.before)
        figures.update(SECTIONS[name](**kwargs))
        print()
    figures["machine"] = f"{platform.machine()} {platform.processor() or ''} {usable_cores()} cores".strip()
    print(json.dumps(figures))
    return 0


main = cli.entry(_main)

if __name__ == "__main__":
    sys.exit(main())
