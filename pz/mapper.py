"""The object mapper: one sensed frame in, a pose measurement and a grown model out.

Per frame (paper, Sec. 3 and supplementary C): detect the object; at the first detection
fix the object frame O (``perception.initial_object_pose``) and start the point cloud P;
afterwards register the frame against P, starting from the estimator's prediction, and on
success merge its points into P, emit the measurement T_world_obj = T_world_cam T_obj_cam^-1
(its noise is the estimator's R), keep a keyframe now and then, and update the Gaussian model. A frame
that fails registration changes nothing.

It does one step and no I/O; the episode runner owns loops, clocks and files.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Annotated

import numpy as np

from render.types import check_rigid

from .cloud import VoxelCloud
from .config import ConfigError, Count, Domain, NonNegative, NonNegativeInt, checked
from .gsmodel import GaussianModel, GaussianModelConfig, ModelUpdate
from .keyframes import Keyframe, KeyframeStore
from .perception import Detection, PerceptionConfig, detect, initial_object_pose
from .registration import Decision, Registrar, RegistrationConfig, RegistrationResult, RegistrationTimes, Track
from .registration import reacquire as hyp
from .registration.reacquire import HypothesesConfig, VerificationConfig

RECOVERIES = ("moved_guess", "hypotheses")


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class MapperConfig:
    """The object model's pieces."""

    perception: PerceptionConfig = PerceptionConfig()
    registration: RegistrationConfig = RegistrationConfig()
    gaussians: GaussianModelConfig = GaussianModelConfig()
    gaussian_model: bool = True  # keep the Gaussian model G_O (off: point cloud only, for registration studies)
    cloud_voxel: Annotated[float, Domain(0.001, 0.1)] = 0.005  # voxel of the object point cloud P, metres
    keyframe_every: Count = 5  # a registered frame becomes a keyframe every this many steps
    max_keyframes: Count = 100  # keyframes kept (thinned evenly when full)
    guess_max_age: NonNegativeInt = 5  # without a prediction, the last measurement is the guess for this many steps
    target_growth: NonNegative = 0.05  # the registration target is rebuilt when P has grown by this share since
    reacquire: bool = True  # after guess_max_age steps without a measurement, a failed frame is retried
    # from the guess moved onto the detection's centroid, then with no guess (the coarse stage)
    recovery: str = "moved_guess"  # a lost track's frames: moved_guess (the guess, then the guess moved onto the
    # detection, then the coarse stage) or hypotheses (floor poses refined and verified by free space, one
    # decision: pz.registration.reacquire; docs/registration.md#reacquisition)
    hypotheses: HypothesesConfig = HypothesesConfig()
    verification: VerificationConfig = VerificationConfig()
    recover_every: Count = 1  # once lost (as above), only every this many frames that see the object are
    # registered, the first one included, each with the whole recovery (1: every frame; docs/registration.md)

    def __post_init__(self):
        if self.recovery not in RECOVERIES:
            raise ConfigError(f"unknown mapper.recovery {self.recovery!r}; valid: {', '.join(RECOVERIES)}")


@dataclasses.dataclass(kw_only=True)
class MapperTimes:
    """Milliseconds per part of one step."""

    detect_ms: float = 0.0
    target_ms: float = 0.0  # rebuilding the registration target from P (now and then)
    register_ms: float = 0.0
    merge_ms: float = 0.0  # into P, and the keyframe copy
    model_ms: float = 0.0  # the Gaussian model's update
    total_ms: float = 0.0


@dataclasses.dataclass(kw_only=True)
class MapperStep:
    """What one frame did."""

    step: int
    detected: bool
    times: MapperTimes
    initialised: bool = False  # this frame fixed the object frame O
    T_world_obj: np.ndarray | None = None  # [4, 4] the pose measurement (None: no measurement)
    registration: RegistrationResult | None = None  # None: not tried (no detection, the first one, or skipped
    # while lost)
    new_voxels: int = 0
    keyframe: bool = False
    model: ModelUpdate | None = None  # the Gaussian model's update, if it ran

    @property
    def ms(self) -> float:
        return self.times.total_ms


class ObjectMapper:
    """Perception, registration and the object's point cloud and keyframes."""

    def __init__(self, cfg: MapperConfig = MapperConfig()):
        self.cfg = cfg
        self.registrar = Registrar(cfg.registration)
        self.cloud = VoxelCloud(cfg.cloud_voxel)
        self.keyframes = KeyframeStore(cfg.max_keyframes)
        self.model = GaussianModel(cfg.gaussians) if cfg.gaussian_model else None
        self.T_world_origin: np.ndarray | None = None  # T_world_obj at the first detection (O_td)
        self.first_step: int | None = None
        self._last: tuple[int, np.ndarray] | None = None  # (step, T_world_obj) of the last measurement
        self._last_keyframe_step = -10**9
        self._target_size = -1
        self._lost_frames = 0  # frames that saw the object since the track was lost, this one included
        self._contradicted = False  # a registration was refused by the turn bound (until one is accepted); read
        # only by track_state, the one place the track's state is decided
        self._past: dict = {}  # the keyframes' PastView by (step, border), for the reverse test
        self._grid: tuple | None = None  # (P's size when built, its DistanceGrid) for the hypotheses
        self._T_true_origin: np.ndarray | None = None  # the oracle's: the true pose at the first detection

    @property
    def initialised(self) -> bool:
        return self.T_world_origin is not None

    @property
    def oracle(self) -> bool:
        """The oracle registration: every detected frame placed at the object's true pose."""
        return self.cfg.registration.kind == "oracle"

    def step(self, step: int, rgb: np.ndarray, depth: np.ndarray, mask: np.ndarray, K: np.ndarray,
             T_world_cam: np.ndarray, T_world_obj_pred: np.ndarray | None = None,
             T_world_obj_true: np.ndarray | None = None) -> MapperStep:
        """Process one frame; ``T_world_obj_pred`` is the estimator's prediction for this step, if
        any, where ICP starts. ``T_world_obj_true``: the object's true pose, which only the oracle
        registration reads (and needs on every frame)."""
        clock = _Clock()
        check_rigid(T_world_cam, "T_world_cam")
        if self.oracle and T_world_obj_true is None:
            raise ValueError("registration.kind = 'oracle' places frames at the object's true pose: "
                             "pass T_world_obj_true on every frame")
        det = detect(rgb, depth, mask, K, self.cfg.perception)
        clock.lap("detect_ms")
        if det is None:
            return MapperStep(step=step, detected=False, times=clock.done())
        if not self.initialised:
            if self.oracle:
                self._T_true_origin = np.asarray(T_world_obj_true, np.float64).copy()
            return self._initialise(step, det, rgb, depth, K, T_world_cam, clock)
        if self.oracle:
            return self._accepted(step, det, rgb, depth, K, T_world_cam, self._oracle(T_world_cam, T_world_obj_true),
                                  clock)
        state = self.track_state(step)
        lost = state == "lost"
        self._lost_frames = self._lost_frames + 1 if lost else 0
        if lost and (self._lost_frames - 1) % self.cfg.recover_every:
            return MapperStep(step=step, detected=True, times=clock.done())
        guess = T_world_obj_pred
        if guess is None and self._last is not None and step - self._last[0] <= self.cfg.guess_max_age:
            guess = self._last[1]
        T_obj_cam_guess = None if guess is None else np.linalg.inv(guess) @ T_world_cam
        still = None if self._last is None else np.linalg.inv(self._last[1]) @ T_world_cam
        track = Track(state=state, T_obj_cam_still=still, steps_since=step - self._last[0] if self._last else 1)
        if len(self.cloud) > (1 + self.cfg.target_growth) * self._target_size:
            self.registrar.set_target(self.cloud.points, self.cloud.colors)
            self._target_size = len(self.cloud)
        clock.lap("target_ms")
        frame = self.registrar.frame(det.points_cam, det.colors)
        if lost:
            reg = self._recover(self.registrar, frame, det, depth, K, T_world_cam, guess, track, self._last[1])
        else:
            reg = self.registrar.register(frame, T_obj_cam_guess=T_obj_cam_guess, track=track)
        clock.lap("register_ms")
        if reg.decision.refusal == "turn":
            self._contradicted = True  # the result or the prediction is wrong, until a frame is merged again
        if not reg.ok:
            return MapperStep(step=step, detected=True, registration=reg, times=clock.done())
        return self._accepted(step, det, rgb, depth, K, T_world_cam, reg, clock)

    def _accepted(self, step: int, det: Detection, rgb, depth, K, T_world_cam, reg: RegistrationResult,
                  clock: _Clock) -> MapperStep:
        """A registered frame: merged into P, a measurement, perhaps a keyframe, the model updated."""
        T_world_obj = T_world_cam @ np.linalg.inv(reg.T_obj_cam)
        new = self._merge(det, reg.T_obj_cam)
        view = self._view(step, det, rgb, depth, K, reg.T_obj_cam)
        is_kf = self._maybe_keyframe(view)
        clock.lap("merge_ms")
        upd = self.model.update(view, list(self.keyframes)) if self.model is not None else None
        clock.lap("model_ms")
        self._last = (step, T_world_obj)
        self._contradicted = False
        return MapperStep(step=step, detected=True, T_world_obj=T_world_obj,
                          registration=reg, new_voxels=new, keyframe=is_kf, times=clock.done(), model=upd)

    @property
    def last_measurement(self) -> tuple[int, np.ndarray] | None:
        """(step, T_world_obj) of the latest measurement (the first detection counts)."""
        return self._last

    def points_world(self, T_world_obj: np.ndarray) -> np.ndarray:
        """P [V, 3] placed in the world by a pose of O."""
        p = self.cloud.points
        return p @ T_world_obj[:3, :3].T + T_world_obj[:3, 3]

    # -- internals

    def probe_lost(self, depth: np.ndarray, rgb: np.ndarray, mask: np.ndarray, K: np.ndarray,
                   T_world_cam: np.ndarray, T_world_obj_pred: np.ndarray,
                   T_world_obj_last: np.ndarray, steps_since: int) -> RegistrationResult | None:
        """How a lost track's frame would be registered now: the track last measured at
        ``T_world_obj_last`` ``steps_since`` steps ago, the estimator's coasted prediction the only
        guess, against today's P. The same recovery as ``step`` runs on a fork of the registrar;
        nothing is merged and the mapper is left as it was (a harness's probe, ``bench.perf
        registration``). None if nothing is detected."""
        if not self.initialised or self.oracle:
            raise RuntimeError("probe_lost needs an initialised mapper with a registration of its own")
        det = detect(rgb, depth, mask, K, self.cfg.perception)
        if det is None:
            return None
        track = Track(state="lost", T_obj_cam_still=np.linalg.inv(T_world_obj_last) @ T_world_cam,
                      steps_since=steps_since)
        registrar = self.registrar.fork()
        if len(self.cloud) > (1 + self.cfg.target_growth) * self._target_size:  # as step would, on the fork only
            registrar.set_target(self.cloud.points, self.cloud.colors)
        frame = registrar.frame(det.points_cam, det.colors)
        grid = self._grid  # the hypotheses' grid of P, which must stay the one step built
        try:
            return self._recover(registrar, frame, det, depth, K, T_world_cam, T_world_obj_pred, track,
                                 T_world_obj_last)
        finally:
            self._grid = grid

    def _recover(self, registrar: Registrar, frame, det: Detection, depth, K, T_world_cam, guess: np.ndarray | None,
                 track: Track, T_world_obj_last: np.ndarray) -> RegistrationResult:
        """A lost track's frame through the configured recovery (``recovery``)."""
        if self.cfg.recovery == "hypotheses":
            g = None if guess is None else np.linalg.inv(guess) @ T_world_cam
            return self._hypotheses(registrar, frame, det, depth, K, T_world_cam, g, T_world_obj_last)
        reg = registrar.register(frame, T_obj_cam_guess=None if guess is None else np.linalg.inv(guess) @ T_world_cam,
                                 track=track)
        if not reg.ok and self.cfg.reacquire and guess is not None:
            reg = self._reacquire(registrar, frame, det, T_world_cam, guess, reg, track)
        return reg

    def _oracle(self, T_world_cam: np.ndarray, T_world_obj_true) -> RegistrationResult:
        """The frame at the true pose: O moves with the body, T_world_O = T_true T_true_td^-1 T_world_O_td."""
        T_world_o = np.asarray(T_world_obj_true, np.float64) @ np.linalg.inv(self._T_true_origin) @ self.T_world_origin
        return RegistrationResult(ok=True, T_obj_cam=np.linalg.inv(T_world_o) @ T_world_cam,
                                  decision=Decision(ok=True, source="oracle"), coarse_inliers=0,
                                  times=RegistrationTimes())

    def track_state(self, step: int) -> str:
        """The track's state at ``step`` (``pz.registration.records.TRACK_STATES``): lost after more
        than ``guess_max_age`` steps without a measurement; contradicted after a ``turn`` refusal
        until a frame is merged; else tracking. It picks a frame's path (the recovery when lost)
        and, with where a pose came from, its tests (``pz.registration.accept.TESTS``)."""
        if self._last is None or step - self._last[0] > self.cfg.guess_max_age:
            return "lost"
        return "contradicted" if self._contradicted else "tracking"

    def _hypotheses(self, registrar: Registrar, frame, det: Detection, depth, K, T_world_cam, T_obj_cam_guess,
                    T_world_obj_last: np.ndarray) -> RegistrationResult:
        """A lost track's frame: the coasted guess and the best distinct floor poses (the last
        measurement's tilt and height, every yaw, P's centre over the detection's), each refined
        and verified by free space (``Registrar.reacquire``)."""
        hc = self.cfg.hypotheses
        starts = [] if T_obj_cam_guess is None else [T_obj_cam_guess]
        view = hyp.FrameView(depth=depth, K=np.asarray(K, np.float64))
        if hc.upright:
            if self._grid is None or self._grid[0] != self._target_size:
                self._grid = (self._target_size, hyp.DistanceGrid(self.cloud.points))
            seen = det.points_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
            judge = None
            if hc.free_space_points:
                vc = self.cfg.verification
                judge = (hyp.even(self.cloud.points, hc.free_space_points), T_world_cam, view,
                         hyp.smallest_depth(view, vc.border_px), det.mask, vc)
            scored = hyp.floor_hypotheses(seen, T_world_obj_last, self.cloud.points, self._grid[1], hc, judge)
            starts += [np.linalg.inv(T) @ T_world_cam for T in hyp.best_distinct(scored, hc.refine, hc)]
        return registrar.reacquire(frame, starts, view, det.mask, self.cfg.verification, self._past_views())

    def _past_views(self) -> list:
        """Up to ``verification.past_views`` keyframes, evenly spaced, for the reverse free-space test."""
        vc, kfs = self.cfg.verification, list(self.keyframes)
        if not vc.past_views or not kfs:
            return []
        out = []
        for kf in hyp.even(np.array(kfs, dtype=object), vc.past_views):
            key = (kf.step, vc.border_px)
            if key not in self._past:
                self._past[key] = hyp.PastView(T_obj_cam=kf.T_obj_cam, K=kf.K, d_near=hyp.smallest_depth(
                    hyp.FrameView(depth=kf.depth, K=kf.K), vc.border_px))
            out.append(self._past[key])
        return out

    def _reacquire(self, registrar: Registrar, frame, det: Detection, T_world_cam, guess: np.ndarray,
                   failed: RegistrationResult, track: Track = Track(state="lost")):
        """The object seen again after a gap, its predicted pose too far off for ICP: the guess
        moved so that P's centroid sits over the detection's (on the floor plane; partial views
        bias it by a fraction of the object's size), then no guess at all. The frame's first
        registration has searched near the guess already, and the moved guess would search the
        same poses (they depend on its rotation and height, which it keeps), so it does not. The
        moved guess is made up, not predicted, so its result must pass the strict test, as the coarse
        stage's: ICP from it on a track lost for steps can settle about the wrong axis and leave a
        ghost in P (docs/registration.md#acceptance)."""
        seen = det.points_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        placed = guess[:3, :3] @ self.cloud.points.mean(0) + guess[:3, 3]
        moved = guess.copy()
        moved[:2, 3] += seen.mean(0)[:2] - placed[:2]
        for T in (moved, None):
            reg = registrar.register(frame, T_obj_cam_guess=None if T is None else np.linalg.inv(T) @ T_world_cam,
                                     search=False, track=track, source="guess" if T is None else "moved")
            if reg.ok:
                return reg
        return failed

    def _initialise(self, step, det: Detection, rgb, depth, K, T_world_cam, clock: _Clock) -> MapperStep:
        p_world = det.points_cam @ T_world_cam[:3, :3].T + T_world_cam[:3, 3]
        self.T_world_origin = initial_object_pose(p_world)
        self.first_step = step
        T_obj_cam = np.linalg.inv(self.T_world_origin) @ T_world_cam
        new = self._merge(det, T_obj_cam)
        view = self._view(step, det, rgb, depth, K, T_obj_cam)
        self._maybe_keyframe(view, force=True)
        self._last = (step, self.T_world_origin)
        clock.lap("merge_ms")
        if self.model is not None:
            self.model.initialise(view)
        clock.lap("model_ms")
        return MapperStep(step=step, detected=True, initialised=True, T_world_obj=self.T_world_origin.copy(),
                          new_voxels=new, keyframe=True, times=clock.done())

    def _merge(self, det: Detection, T_obj_cam: np.ndarray) -> int:
        p = det.points_cam @ T_obj_cam[:3, :3].T + T_obj_cam[:3, 3]
        return self.cloud.add(p, det.colors)

    def _view(self, step, det: Detection, rgb, depth, K, T_obj_cam) -> Keyframe:
        """The frame as a keyframe (its own copies of the images: the caller may reuse its buffers)."""
        p = det.points_cam @ T_obj_cam[:3, :3].T + T_obj_cam[:3, 3]
        return Keyframe(
            step=step,
            T_obj_cam=T_obj_cam.copy(),
            K=np.asarray(K, np.float64).copy(),
            rgb=np.array(rgb, np.uint8),
            depth=np.nan_to_num(depth, nan=0.0).astype(np.float32),
            mask=det.mask.copy(),
            uv=det.uv,
            points_obj=p,
            colors=det.colors,
        )

    def _maybe_keyframe(self, view: Keyframe, force: bool = False) -> bool:
        if not force and view.step - self._last_keyframe_step < self.cfg.keyframe_every:
            return False
        self.keyframes.add(view)
        self._last_keyframe_step = view.step
        return True


class _Clock:
    """Laps of one step into a MapperTimes."""

    def __init__(self):
        self.times = MapperTimes()
        self._start = self._t = time.perf_counter()

    def lap(self, field: str) -> None:
        t = time.perf_counter()
        setattr(self.times, field, getattr(self.times, field) + 1e3 * (t - self._t))
        self._t = t

    def done(self) -> MapperTimes:
        self.times.total_ms = 1e3 * (time.perf_counter() - self._start)
        return self.times
