"""How often a lost track is found again, by how much of the returning view P could explain.

``python -m bench.reacquire`` runs a method's episodes (Paparazzo by default) with a probe that
looks, for every frame that sees the object while the track is lost (no measurement for more
than ``mapper.guess_max_age`` steps), at what the truth says about it: the share of its points
within 1 cm of P placed at the object's true pose (its overlap with P, before it is merged),
whether the mapper registered it, tried it (``recover_every`` skips some) and how long that
took, whether the true pose passes the free-space test (``mapper.verification``), and where a
registration was accepted, whether it is wrong (more than 5 deg or 2 cm from the true pose).
It prints, per overlap bin (< 10, 10-30, 30-60, >= 60 %), the frames, the shares tried and
registered, the wrong ones and the refusals by code, writes ``reacquire.json``, and prints its
figures as JSON on the last line. The probe only reads: the episodes are the ones
``bench.tables`` runs.
"""

from __future__ import annotations

import argparse
import collections
import json
import math
import pathlib
import sys

import numpy as np
from scipy.spatial import cKDTree

from bench import cli
from bench.runner import Task, episode
from bench.store import EpisodeKey
from pz.geometry import pose_error
from pz.perception import backproject
from pz.registration.reacquire import FrameView, even, free_space, smallest_depth

BINS = ((0.0, 0.1, "< 10 %"), (0.1, 0.3, "10-30 %"), (0.3, 0.6, "30-60 %"), (0.6, 1.01, ">= 60 %"))
WRONG_DEG, WRONG_MM = 5.0, 20.0


class LostFrameProbe:
    """An episode observer: one record per frame that saw the object while the track was lost."""

    def __init__(self, max_age: int):
        self.max_age = max_age
        self.records: list[dict] = []
        self._before = np.zeros((0, 3))  # P as it stood before this step's merge
        self._last: int | None = None  # the step of the last measurement
        self._T_true_td = None

    def start(self, world, policy) -> None:
        pass

    def end(self, result) -> None:
        pass

    def step(self, v) -> None:
        f, mapper = v.step.frame, v.pipeline.mapper
        if f.initialised:
            self._T_true_td = np.asarray(v.truth.T_world_obj, np.float64)
        lost = self._last is not None and v.k - self._last > self.max_age
        if lost and f.detected and not f.initialised and len(self._before):
            self.records.append(self._record(v, f, mapper))
        if f.T_world_obj is not None:
            self._last = v.k
        self._before = mapper.cloud.points.copy()

    def _record(self, v, f, mapper) -> dict:
        T_true_o = v.truth.T_world_obj @ np.linalg.inv(self._T_true_td) @ mapper.T_world_origin
        o = v.obs
        vv, uu = np.nonzero(o.mask & np.isfinite(o.depth) & (o.depth > 0))
        K = o.K
        cam = backproject(o.depth, K, np.stack([uu, vv], 1))
        T_obj_cam = np.linalg.inv(T_true_o) @ o.T_world_cam
        p = cam @ T_obj_cam[:3, :3].T + T_obj_cam[:3, 3]
        d, _ = cKDTree(self._before).query(p, distance_upper_bound=0.01)
        reg = f.registration
        refusal = "" if reg is None or reg.ok else reg.decision.category
        rec = {"step": v.k, "overlap": float(np.mean(np.isfinite(d))), "tried": reg is not None,
               "registered": f.T_world_obj is not None, "refusal": refusal, "register_ms": f.times.register_ms}
        vc = mapper.cfg.verification
        view = FrameView(depth=o.depth, K=np.asarray(K, np.float64))
        verdict = free_space(even(self._before, vc.points), T_obj_cam, view, smallest_depth(view, vc.border_px),
                             o.mask, vc)
        rec.update(true_testable=verdict.testable, true_violations=verdict.violation_share,
                   true_passes=verdict.testable >= vc.min_testable and verdict.violation_share <= vc.max_violations)
        if f.T_world_obj is not None:
            deg, mm = pose_error(f.T_world_obj, T_true_o)
            rec.update(error_deg=deg, error_mm=mm, wrong=deg > WRONG_DEG or mm > WRONG_MM)
        return rec


def summarise(records: list[dict]) -> list[dict]:
    """Per overlap bin: frames, tried, registered, wrong (shares in %) and the refusals by code."""
    out = []
    for lo, hi, name in BINS:
        r = [x for x in records if lo <= x["overlap"] < hi]
        n = len(r)
        reg = [x for x in r if x["registered"]]
        refusals = collections.Counter(x["refusal"] for x in r if x["tried"] and not x["registered"])
        out.append({"bin": name, "frames": n, "tried_pct": _pct(sum(x["tried"] for x in r), n),
                    "true_passes_pct": _pct(sum(x.get("true_passes", False) for x in r), n),
                    "registered_pct": _pct(len(reg), n), "wrong": sum(x["wrong"] for x in reg),
                    "refusals": dict(sorted(refusals.items()))})
    return out


def _pct(a: int, n: int) -> float:
    return 100.0 * a / n if n else math.nan


def _main(argv) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.reacquire", description=__doc__.split("\n\n")[0])
    cli.add_config_options(ap)
    cli.add_design_options(ap, methods="paparazzo")
    ap.add_argument("--out", help="folder for reacquire.json (default: out/reacquire/NAME)")
    args = ap.parse_args(argv)
    try:
        cfg, methods = cli.configured(args)
        if args.print_config:
            return cli.print_config(cfg)
        out = pathlib.Path(args.out or f"out/reacquire/{cfg.name}")
        cli.check_out(out)
        records: list[dict] = []
        cells = [(m, s, o, mo, r) for m in methods for s, o in cfg.scene_objects() for mo in cfg.design.motions
                 for r in range(cfg.design.runs)]
        from tqdm import tqdm

        for m, s, o, mo, r in tqdm(cells, desc="episodes", file=sys.stderr):
            probe = LostFrameProbe(cfg.mapper.guess_max_age)
            key = EpisodeKey(method=m, scene=s, object=o, motion=mo, run=r, config_hash=cfg.config_hash(m))
            episode(cfg, Task(key=key, seed=cfg.seed + r), observers=(probe,))
            records += [{**x, "method": m, "scene": s, "object": o, "motion": mo, "run": r} for x in probe.records]
    except cli.STOPS as err:
        return cli.stopped(err, None)
    table = summarise(records)
    print(f"{len(records)} frames saw the object while the track was lost, over {len(cells)} episodes "
          f"({cfg.describe()})")
    print(f"{'overlap at the true pose':26s} {'frames':>7s} {'tried %':>8s} {'registered %':>13s} {'wrong':>6s} "
          f"{'truth verified %':>17s}  refused")
    for b in table:
        print(f"{b['bin']:26s} {b['frames']:7d} {b['tried_pct']:8.1f} {b['registered_pct']:13.1f} {b['wrong']:6d} "
              f"{b['true_passes_pct']:17.1f}  " + ", ".join(f"{k} {v}" for k, v in b["refusals"].items()))
    tried = [x["register_ms"] for x in records if x["tried"]]
    if tried:
        print(f"a tried frame's registration: median {np.median(tried):.0f} ms over {len(tried)} frames")
    out.mkdir(parents=True, exist_ok=True)
    (out / "reacquire.json").write_text(json.dumps({"config": cfg.describe(), "episodes": len(cells), "bins": table,
                                                    "frames": records}, indent=1))
    print(f"wrote {out / 'reacquire.json'}", file=sys.stderr)
    print(json.dumps(figures(records, table)))
    return 0


_KEYS = {"< 10 %": "lt10", "10-30 %": "10_30", "30-60 %": "30_60", ">= 60 %": "ge60"}


def figures(records: list[dict], table: list[dict]) -> dict:
    """The run's headline figures: per bin the share of all its lost frames registered (%, NaN for
    an empty bin), and the share of the registered ones that are wrong."""
    registered = [x for x in records if x["registered"]]
    out = {f"registered_share_overlap_{_KEYS[b['bin']]}": b["registered_pct"] for b in table}
    out.update(lost_frames=len(records), registered=len(registered), wrong=sum(x["wrong"] for x in registered),
               wrong_share=_pct(sum(x["wrong"] for x in registered), len(registered)),
               tried_share=_pct(sum(x["tried"] for x in records), len(records)))
    return out


main = cli.entry(_main)

if __name__ == "__main__":
    sys.exit(main())
