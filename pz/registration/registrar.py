"""The registrar: the stages run in turn on one frame, one decision out."""

from __future__ import annotations

import collections
import copy
import dataclasses
import logging
import time

import numpy as np

from ..geometry import pose_error
from . import accept, coarse, refine
from . import reacquire as hyp
from . import search as search_stage
from .clouds import Frame, Pyramid, o3d, open3d_threads
from .config import RegistrationConfig
from .records import Decision, RegistrationResult, RegistrationTimes, Track

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Attempt:
    """One start refined and judged."""

    decision: Decision
    T: np.ndarray | None
    fit: refine.PlaneFit | None

    @property
    def ok(self) -> bool:
        return self.decision.ok


class Registrar:
    """Registers frames against a target cloud P in O; ``set_target`` whenever P has changed."""

    def __init__(self, cfg: RegistrationConfig = RegistrationConfig()):
        self.cfg = cfg
        self._target: Pyramid | None = None
        self._target_version = 0  # counts set_target calls: a frame's coarse result holds for one target
        self._kd = None  # (target version, cKDTree of P's finest level) for the slide test
        self._calls = 0  # RANSAC runs so far: each gets its own stream
        self._rmses = collections.deque(maxlen=max(cfg.accept.recheck_window, 1))  # of the accepted frames

    def set_target(self, points: np.ndarray, colors: np.ndarray) -> None:
        """P's points [V, 3] in O and colours [V, 3] in [0, 1]."""
        with open3d_threads(self.cfg.threads):
            self._target = Pyramid(points, colors, self.cfg, normals=True)
        self._target_version += 1

    def fork(self) -> Registrar:
        """A registrar on the same target whose registrations leave this one's state (its recent
        fits, its RANSAC streams) untouched: a probe's."""
        twin = copy.copy(self)
        twin._rmses = collections.deque(self._rmses, maxlen=self._rmses.maxlen)
        return twin

    def frame(self, points_cam: np.ndarray, colors: np.ndarray) -> Frame:
        """A frame's points [M, 3] (camera frame) and colours, to register from one guess or
        several: its down-sampled levels and its coarse result are computed once."""
        return Frame(points_cam, colors)

    def register(self, points_cam, colors: np.ndarray | None = None, T_obj_cam_guess: np.ndarray | None = None,
                 search: bool = True, track: Track | None = None, source: str = "guess") -> RegistrationResult:
        """Register a frame's points [M, 3] (camera frame, colours [M, 3]) against P.

        ``T_obj_cam_guess``: the camera's pose in O to start from (None: the coarse stage).
        ``points_cam`` may also be a ``Frame`` (then without ``colors``), which later calls with
        other guesses reuse. ``search=False`` skips the search near the guess (a caller that ran
        it already: its starting poses depend on the guess's rotation and height only).
        ``track``: the track's state and what the turn bound reads (None: a track being tracked,
        no turn bound). ``source``: where the guess came from, ``guess`` (the estimator's
        prediction) or ``moved`` (a start the caller made up for a lost track); with the track's
        state it picks the tests (``accept.TESTS``)."""
        if self._target is None:
            raise RuntimeError("set_target() before register()")
        if source not in ("guess", "moved"):
            raise ValueError(f"a guess comes from the prediction ('guess') or is made up ('moved'), not {source!r}")
        frame = points_cam if isinstance(points_cam, Frame) else Frame(points_cam, colors)
        guess = None if T_obj_cam_guess is None else np.asarray(T_obj_cam_guess, np.float64)
        with open3d_threads(self.cfg.threads):
            if self.cfg.kind == "paper":
                return self._register_paper(frame, guess)
            return self._register(frame, guess, search, track, source)

    def judge(self, frame: Frame, T_obj_cam: np.ndarray, source: str = "guess",
              track: Track | None = None) -> Decision:
        """The acceptance test on the frame at pose ``T_obj_cam`` as it stands (no ICP), as a pose from ``source``."""
        src = frame.pyramid(self.cfg)
        dist = self._distances(src)[-1]
        with open3d_threads(self.cfg.threads):
            s, t = src.levels[-1], self._target.levels[-1]
            r = o3d().pipelines.registration.evaluate_registration(s, t, dist, T_obj_cam)
        a = refine.Alignment(T=np.asarray(T_obj_cam, np.float64), source=s, target=t,
                             corr=np.asarray(r.correspondence_set), open3d_fitness=float(r.fitness), distance=dist)
        return accept.judge(a, self.cfg, self._target_points, max(src.spacing, self._target.spacing), source,
                            track, self._tree(a.target))[0]

    @property
    def recheck_rmse(self) -> float:
        """Above this RMSE a result is rechecked (inf before any frame was accepted, or when off)."""
        cfg = self.cfg
        if cfg.accept.recheck_window <= 0 or cfg.accept.recheck_gain <= 0 or not self._rmses:
            return float("inf")
        return max(cfg.accept.recheck_floor, cfg.accept.recheck_gain * float(np.median(self._rmses)))

    # -- the stages in turn

    def _register(self, frame: Frame, guess: np.ndarray | None, search: bool,
                  track: Track | None, source: str = "guess") -> RegistrationResult:
        cfg = self.cfg
        times = RegistrationTimes()
        t0 = time.perf_counter()
        src = frame.pyramid(cfg)  # both ICPs use the target's normals only
        if len(src.levels[-1].points) < cfg.min_points:
            times.prepare_ms += 1e3 * (time.perf_counter() - t0)
            return self._refused(Decision(ok=False, refusal="points", source="",
                                          detail="too few points after down-sampling"), times)
        dists = self._distances(src)  # sparse frames (a far object, a small image) get distances to match
        times.prepare_ms += 1e3 * (time.perf_counter() - t0)

        init, start, inliers = guess, source, 0
        if guess is None or cfg.coarse.when == "always":
            T_c, inliers, ok_c = self._coarse_once(frame, src, times)
            if ok_c and coarse.near(T_c, guess, cfg):
                init, start = T_c, "coarse"
        if init is None:
            return self._refused(Decision(ok=False, refusal="coarse", source="",
                                          detail=f"coarse registration found too few inliers ({inliers})"),
                                 times, inliers)
        best = self._attempt(src, init, dists, times, start, track)
        tried = [best.decision]
        if not best.ok and start != "coarse" and cfg.coarse.when == "fallback":
            T_c, inliers, ok_c = self._coarse_once(frame, src, times)
            if ok_c and coarse.near(T_c, init, cfg):
                best = self._attempt(src, T_c, dists, times, "coarse", track)
                tried.append(best.decision)
        # a result that fits far worse than the recent frames did is often a wrong local minimum
        # (the jug's body turned by one facet): the search looks for a better one near the guess
        can_search = cfg.search.enabled and search and guess is not None
        suspect = best.ok and best.decision.rmse > self.recheck_rmse
        if can_search and (suspect or not best.ok):
            for T_s in search_stage.search(src, self._target, guess, cfg, times):
                r = self._attempt(src, T_s, dists, times, "search", track)
                tried.append(r.decision)
                if r.ok and (not best.ok or r.decision.rmse < best.decision.rmse):
                    best = r
                    if not suspect:
                        break
        if best.ok and suspect and can_search and "suspect" in accept.row(best.decision.source, track).checks:
            # a coasted guess, or one the turn bound contradicted, and the search found nothing better:
            # a fit this much worse than the frames' before is kept only if it passes the strict test
            refusal, detail = accept.strict_refusal(best.decision, cfg)
            if refusal:
                detail = (f"{detail} (strict: RMSE above the recheck's {1e3 * self.recheck_rmse:.1f} mm "
                          f"and the search found no better)")
                d = dataclasses.replace(best.decision, ok=False, refusal=refusal, detail=detail, strict=True)
                tried = [d if t is best.decision else t for t in tried]
                best = _Attempt(decision=d, T=None, fit=best.fit)
        if not best.ok:
            return self._refused(_closest(tried), times, inliers, tuple(tried))
        self._rmses.append(best.decision.rmse)
        return RegistrationResult(ok=True, T_obj_cam=best.T, decision=best.decision, coarse_inliers=inliers,
                                  times=times, rechecked=suspect and can_search, attempts=tuple(tried))

    def reacquire(self, frame: Frame, starts: list[np.ndarray], view: hyp.FrameView, mask: np.ndarray,
                  vcfg: hyp.VerificationConfig, past: list[hyp.PastView] = ()) -> RegistrationResult:
        """A lost track's frame from each of ``starts`` (camera poses in O: the hypotheses), each
        refined by point-to-plane ICP on P's expected overlap and judged by the free-space test
        against the whole depth image (``view``; ``mask``: the object's pixels): one decision, the
        best-scoring pose that passes, or the refusal of the best-scoring one; with ``past`` (earlier
        accepted views), the frame's points are tested against what those saw too, the reverse test
        (``pz.registration.reacquire``)."""
        if self._target is None:
            raise RuntimeError("set_target() before reacquire()")
        cfg = self.cfg
        times = RegistrationTimes()
        with open3d_threads(cfg.threads):
            t0 = time.perf_counter()
            src = frame.pyramid(cfg)
            if len(src.levels[-1].points) < cfg.min_points:
                return self._refused(Decision(ok=False, refusal="points", source="hypotheses",
                                              detail="too few points after down-sampling"), times)
            dists = self._distances(src)
            spacing = max(src.spacing, self._target.spacing)
            P = self._target_points
            P_sub = hyp.even(P, vcfg.points)
            d_near = hyp.smallest_depth(view, vcfg.border_px)
            frame_pts = hyp.even(frame.points_cam, vcfg.frame_points)
            times.prepare_ms += 1e3 * (time.perf_counter() - t0)

            def overlap(points_cam, T, dist):
                return accept.expected_overlap(points_cam, T, P, cfg.accept.overlap_cell * spacing, dist)

            judged = []
            for T0 in starts:
                a = refine.icp(src, self._target, T0, dists, cfg, times, False, overlap)
                if a.T is None or not np.isfinite(a.T).all():
                    continue
                fit = refine.plane_fit(a.source, a.target, a.T, a.corr)
                t1 = time.perf_counter()
                verdict = hyp.free_space(P_sub, a.T, view, d_near, mask, vcfg)
                if past:
                    q = frame_pts @ a.T[:3, :3].T + a.T[:3, 3]
                    covered, through = hyp.seen_through(q, past, vcfg.margin)
                    verdict = dataclasses.replace(verdict, seen_testable=covered, seen_through=through)
                times.coarse_ms += 1e3 * (time.perf_counter() - t1)
                judged.append((self._verdict(verdict, fit, a, vcfg), verdict, fit, a))
        if not judged:
            return self._refused(Decision(ok=False, refusal="refine", source="hypotheses",
                                          detail=f"ICP failed from all {len(starts)} hypotheses"), times)
        judged.sort(key=lambda j: -j[1].score(vcfg))
        passing = [j for j in judged if j[0].ok]
        attempts = tuple(j[0] for j in judged)
        if not passing:
            return self._refused(judged[0][0], times, attempts=attempts)
        d, verdict, fit, a = passing[0]
        rival = next((j for j in passing[1:] if hyp.distinct(np.linalg.inv(j[3].T), np.linalg.inv(a.T), _SAME)
                      and j[1].score(vcfg) > vcfg.ambiguity * verdict.score(vcfg)), None)
        if rival is not None:
            d = dataclasses.replace(d, ok=False, refusal="ambiguous",
                                    detail=f"another pose {_apart(rival[3].T, a.T)} away is as consistent (score "
                                           f"{rival[1].score(vcfg):.0f} against {verdict.score(vcfg):.0f})")
            return self._refused(d, times, attempts=attempts)
        self._rmses.append(d.rmse)
        return RegistrationResult(ok=True, T_obj_cam=a.T, decision=d, coarse_inliers=0, times=times,
                                  attempts=attempts)

    def _verdict(self, v: hyp.Verdict, fit: refine.PlaneFit, a: refine.Alignment,
                 vcfg: hyp.VerificationConfig) -> Decision:
        """The one decision on a hypothesis refined: its tests in order, the first failed one its refusal."""
        base = dict(source="hypotheses", strict=False, fitness=a.open3d_fitness, rmse=fit.rmse,
                    overlap_points=v.evidence, constraint=fit.weakest)
        if v.testable < vcfg.min_testable:
            return Decision(ok=False, refusal="unverifiable", detail=f"{v.testable} of P's points testable "
                            f"(< {vcfg.min_testable})", **base)
        if v.violation_share > vcfg.max_violations:
            return Decision(ok=False, refusal="free_space", detail=f"{v.violations} of {v.testable} testable points "
                            f"of P in space the camera saw empty (> {100 * vcfg.max_violations:g} %)", **base)
        if not fit.rmse <= self.cfg.accept.ordinary.rmse:
            return Decision(ok=False, refusal="rmse", detail=f"RMSE {1e3 * fit.rmse:.2f} mm > "
                            f"{1e3 * self.cfg.accept.ordinary.rmse:.2f}", **base)
        return Decision(ok=True, **base)

    def _register_paper(self, frame: Frame, guess: np.ndarray | None) -> RegistrationResult:
        """The paper's registration: the coarse stage on every frame, Colored ICP over the stages
        from its result (from the guess where it finds too few inliers), and every result ICP
        converged on merged. Its only refusals are the ones with nothing to merge: too few points,
        no start, ICP failed, or fewer correspondences than a pose has unknowns."""
        cfg = self.cfg
        times = RegistrationTimes()
        t0 = time.perf_counter()
        src = frame.pyramid(cfg)
        times.prepare_ms += 1e3 * (time.perf_counter() - t0)
        if len(src.levels[-1].points) < cfg.min_points:
            return self._refused(Decision(ok=False, refusal="points", source="",
                                          detail="too few points after down-sampling"), times)
        T_c, inliers, ok_c = self._coarse_once(frame, src, times)
        init, start = (T_c, "coarse") if ok_c else (guess, "guess")
        if init is None:
            return self._refused(Decision(ok=False, refusal="coarse", source="",
                                          detail=f"coarse registration found too few inliers ({inliers})"),
                                 times, inliers)
        a = refine.icp(src, self._target, init, self._distances(src), cfg, times, colored=True)
        fit = None if a.T is None else refine.plane_fit(a.source, a.target, a.T, a.corr)
        if fit is None or not np.isfinite(fit.rmse):
            detail = a.error or f"{0 if a.corr is None else len(a.corr)} correspondences at the final pose"
            return self._refused(Decision(ok=False, refusal="refine", source=start, detail=detail), times, inliers)
        d = Decision(ok=True, source=start, fitness=a.open3d_fitness, rmse=fit.rmse, overlap=1.0,
                     overlap_points=len(a.corr), constraint=fit.weakest)
        return RegistrationResult(ok=True, T_obj_cam=a.T, decision=d, coarse_inliers=inliers, times=times,
                                  attempts=(d,))

    def _attempt(self, src: Pyramid, init: np.ndarray, dists: list[float], times: RegistrationTimes, source: str,
                 track: Track | None) -> _Attempt:
        """Coarse-to-fine ICP from ``init`` (a pose from ``source``), judged by its tests (``accept.TESTS``).

        ``point_to_plane+colored_icp``: point-to-plane, and where its result leaves a direction
        weakly pinned (weakest below ``colored_below``: a face and a sliver of another), Colored
        ICP from the same start, whose result is kept if it passes."""
        cfg = self.cfg
        spacing = max(src.spacing, self._target.spacing)
        tried: list[_Attempt] = []  # every ICP run of this start, for the check against a drag

        def overlap(points_cam, T, dist):
            return accept.expected_overlap(points_cam, T, self._target_points, cfg.accept.overlap_cell * spacing, dist)

        def icp(colored: bool, whole_first: bool) -> _Attempt:
            a = refine.icp(src, self._target, init, dists, cfg, times, colored, overlap, whole_first)
            d, fit = accept.judge(a, cfg, self._target_points, spacing, source, track, self._tree(a.target))
            att = _Attempt(decision=d, T=a.T if d.ok else None, fit=fit)
            tried.append(att)
            return att

        def run(colored: bool) -> _Attempt:
            """ICP on the expected overlap, and again with a first stage on the whole frame, which
            pulls in a guess far off (after a bounce) but lets new surface drag the view: the
            better fit of those that pass (docs/registration.md#acceptance)."""
            res = icp(colored, False)
            alt = icp(colored, True)
            return alt if alt.ok and (not res.ok or alt.decision.rmse < res.decision.rmse) else res

        def undragged(best: _Attempt) -> _Attempt:
            return _undragged(best, tried, cfg.accept.drag_margin)

        if cfg.refine.method != "point_to_plane+colored_icp":
            return undragged(run(cfg.refine.method == "colored_icp"))
        res = run(False)
        # Colored ICP pins a sliding direction of a frame that lies on P; a frame that mostly
        # missed P from this start (its overlap or fitness refused) is not what it is for
        d = res.decision
        on_p = d.refusal not in ("refine", "overlap", "fitness")
        if on_p and res.fit is not None and np.isfinite(res.fit.rmse) and res.fit.weakest < cfg.refine.colored_below:
            alt = run(True)
            if alt.ok:
                return undragged(alt)
        return undragged(res)

    def _coarse_once(self, frame: Frame, src: Pyramid, times: RegistrationTimes):
        """The coarse stage's result for this frame and target, computed on the frame's first
        call only (it does not depend on the guess)."""
        if frame.coarse is None or frame.coarse[0] != self._target_version:
            frame.coarse = (self._target_version, coarse.coarse(src, self._target, src.spacing, self.cfg,
                                                                self._ransac_seed, times))
        return frame.coarse[1]

    def _ransac_seed(self) -> int:
        self._calls += 1
        return self.cfg.seed + self._calls - 1

    def _distances(self, src: Pyramid) -> list[float]:
        return [max(d, self.cfg.refine.spacing_gain * src.spacing) for _, d in self.cfg.refine.stages]

    def _tree(self, cloud):
        """A ``cKDTree`` of P's finest level when ``cloud`` is that level (built once per target), else
        None (Colored ICP's crop: the slide test builds its own)."""
        if cloud is None or cloud is not self._target.levels[-1]:
            return None
        if self._kd is None or self._kd[0] != self._target_version:
            from scipy.spatial import cKDTree

            self._kd = (self._target_version, cKDTree(np.asarray(cloud.points)))
        return self._kd[1]

    @property
    def _target_points(self) -> np.ndarray:
        return np.asarray(self._target.full.points)

    def _refused(self, decision: Decision, times: RegistrationTimes, inliers: int = 0,
                 attempts: tuple = ()) -> RegistrationResult:
        log.debug("registration refused: %s", decision.detail)
        return RegistrationResult(ok=False, T_obj_cam=None, decision=decision,
                                  coarse_inliers=inliers, times=times, attempts=attempts or (decision,))


# two refined hypotheses are the same pose when this near (ICP from nearby starts ends a little apart)
_SAME = hyp.HypothesesConfig(distinct_deg=10.0, distinct_m=0.03)


def _apart(a: np.ndarray, b: np.ndarray) -> str:
    """How far apart two camera poses in O put the object: "40 deg, 3 cm"."""
    deg, mm = pose_error(np.linalg.inv(a), np.linalg.inv(b))
    return f"{deg:.0f} deg, {mm / 10:.0f} cm"


# the checks of the acceptance test in the order it makes them: a refusal later in it came closer
_ORDER = ("points", "coarse", "refine", "overlap", "fitness", "rmse", "degenerate", "slides", "turn")


def _closest(decisions: list[Decision]) -> Decision:
    """The refused attempt that passed the most of the test's checks (the first of equals).

    Attempts that passed stay among ``decisions`` when a guard refused the one the registrar chose
    over them (a lost track's suspect fit, a dragged view); none of them is reported."""
    return max((d for d in decisions if not d.ok), key=lambda d: _ORDER.index(d.refusal))


def _undragged(best: _Attempt, tried: list[_Attempt], margin: float) -> _Attempt:
    """``best``, or a refusal where another ICP run from the same start ended on a pose that fits
    the frame better (a fitness more than ``margin`` higher, and a lower RMSE) but leaves a
    direction free: then ``best`` passes only because new surface dragged the view along that
    direction until it met P somewhere, moving old surface off P on the way (the jug's body turned
    about its axis until its spout lay on P's handle), which merged would be a ghost, not a
    measurement. A sliver of a new face that pins a face-on box raises the RMSE at P's edge but
    leaves the overlap matched (docs/registration.md#acceptance)."""
    if not best.ok:
        return best
    b = best.decision
    for t in tried:
        d = t.decision
        if d.category == "degenerate" and d.fitness > b.fitness + margin and d.rmse < b.rmse:
            detail = (f"{d.detail}; a run that pins every direction fits worse (fitness {b.fitness:.3f} < "
                      f"{d.fitness:.3f}, RMSE {1e3 * b.rmse:.2f} > {1e3 * d.rmse:.2f} mm): dragged by new surface")
            return _Attempt(decision=dataclasses.replace(d, detail=detail), T=None, fit=t.fit)
    return best
