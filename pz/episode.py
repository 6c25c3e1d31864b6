"""One episode: a policy acts on a world for the step budget while the pipeline maps the object.

Per step k = 0 .. steps-1: the estimator predicts (once the object frame exists), the mapper
takes frame k with that prediction as its guess, the estimator starts (first detection) or is
corrected (a measurement), the gate reads U and the NIS, the reconstruction is scored, and
the policy picks the action that produces frame k+1. Frame 0 comes from ``World.reset``, so
an episode senses ``steps`` frames and takes ``steps - 1`` actions.

Scoring uses ground truth at the first detection only (``pz.metrics.reconstruction_scores``);
coverage is 0 before it. With ``curve_every`` > 1 the reconstruction is scored exactly every
that many steps and at the last one, and the curve is linearly interpolated in between
(``EpisodeResult.scored`` marks the exact steps); the final figures are always exact.

The same seed gives the same episode: the world draws from its own streams of the seed, the
policy from another. No file I/O here; the benchmark owns storage.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Annotated

import numpy as np

from .config import Count, Domain, checked
from .metrics import CoverageTracker, auc, measurement_noise, reconstruction_scores, to_truth_frame, tracking_rmse
from .pipeline import Pipeline, PipelineConfig, PipelineStep
from .policies import Policy, PolicyContext, PolicyInput
from .registration import REFUSALS
from .sim import World

_POLICY_STREAM = 0x706F6C  # the policy's stream of an episode's seed, apart from the world's
PARTS = ("sim", "mapper", "estimator", "scoring", "policy")  # what a step's time is split into


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class EpisodeConfig:
    """The step budget and how the episode is scored."""

    steps: Annotated[int, Domain(2)] = 500  # frames sensed (the paper's episode length)
    tau: Annotated[float, Domain(0.0, 0.1, low_open=True)] = 0.01  # coverage threshold, metres
    curve_every: Count = 1  # score the reconstruction exactly every this many steps


@dataclasses.dataclass(kw_only=True)
class EpisodeResult:
    """What one episode did, step by step, and its scores."""

    method: str
    seed: int
    steps: int
    coverage: float  # percent at the last step
    completeness_cm: float  # at the last step (inf: nothing reconstructed)
    auc: float
    curve: np.ndarray  # [steps] coverage after each step, percent
    scored: np.ndarray  # [steps] bool: the curve's value at this step is exact (not interpolated)
    first_detection: int  # step of the first detection (-1: never)
    detected: np.ndarray  # [steps] bool
    registered: np.ndarray  # [steps] bool: a pose measurement (registered against P; not the first detection)
    modes: list  # [steps] the policy's mode at each step
    actions: np.ndarray  # [steps - 1] int (pz.sim.Action)
    agent_xy_yaw: np.ndarray  # [steps, 3]
    T_world_obj_true: np.ndarray  # [steps, 4, 4]
    T_world_obj_est: np.ndarray  # [steps, 4, 4] the estimator's state after each step (NaN before it starts)
    uncertainty: np.ndarray  # [steps] U = tr(P) (NaN before the estimator starts)
    nis: np.ndarray  # [steps] of the step's measurement (NaN without one)
    gate_mapping: np.ndarray  # [steps] bool: the gate's verdict (Mapping Mode) after each step
    times_ms: dict  # part -> [steps] milliseconds: sim, mapper, estimator, scoring, policy
    points: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))  # [N, 3] the final P in
    # the true object frame at the first detection, as scored (empty: never detected)
    colors: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros((0, 3)))  # [N, 3] its colours in [0, 1]
    T_world_obj_meas: np.ndarray | None = None  # [steps, 4, 4] the pose measurements (NaN where none)
    measurement_r: tuple = ()  # the estimator's measurement noise variances R [6] (rotation, translation)
    nis_bound: float = float("nan")  # the gate's bound on the NIS (the paper's tau_n, or the chi-square quantile)
    registration: dict = dataclasses.field(default_factory=dict)  # counts of the frames' registrations (Recorder)

    @property
    def measured(self) -> int:
        return int(self.registered.sum())

    def summary(self) -> dict:
        """The figures a results table needs, as plain JSON-able values."""
        return {
            "coverage": self.coverage, "completeness_cm": self.completeness_cm, "auc": self.auc,
            "steps": self.steps, "first_detection": self.first_detection,
            "detected": int(self.detected.sum()), "measured": self.measured,
            "gate_mapping_steps": int(self.gate_mapping.sum()),
            "gate_switches": int(np.count_nonzero(np.diff(self.gate_mapping.astype(np.int8)))),
            "mapping_steps": self.modes.count("mapping"),  # steps the policy spent in Mapping Mode
            **dict(zip(("pose_rmse_deg", "pose_rmse_mm"),
                       tracking_rmse(self.T_world_obj_est, self.T_world_obj_true, self.first_detection))),
            **self.noise_summary(),
            **self.registration,
            "ms_per_step": {k: float(np.mean(v)) for k, v in self.times_ms.items()},
        }

    def noise_summary(self) -> dict:
        """The measurements against the truth and R (``pz.metrics.measurement_noise``), and the
        NIS: its median over the measurements and the share of them below 0.5 (the paper's
        tau_n) and below the gate's bound."""
        if self.T_world_obj_meas is None or self.first_detection < 0:
            return {}
        out = measurement_noise(
            self.T_world_obj_meas,
            self.T_world_obj_true,
            self.T_world_obj_est[self.first_detection],
            self.first_detection,
            np.asarray(self.measurement_r),
        )
        nis = self.nis[np.isfinite(self.nis)]
        out["nis_median"] = float(np.median(nis)) if len(nis) else float("nan")
        out["nis_below_0_5"] = float(np.mean(nis < 0.5)) if len(nis) else float("nan")
        out["nis_below_bound"] = float(np.mean(nis < self.nis_bound)) if len(nis) else float("nan")
        return out


class Scorer:
    """Coverage (and, at the last step, completeness) of P against the ground truth.

    Scores exactly every ``curve_every`` steps, at the first detection and at the last step;
    a step where P is unchanged since the last score reuses that score (exact: O and the
    truth at the first detection are fixed), and one where it changed updates the last from
    the voxels that changed (``CoverageTracker``, the same number as a full search). Before the
    first detection coverage is 0."""

    def __init__(self, cfg: EpisodeConfig, gt_points: np.ndarray):
        self.cfg, self.gt = cfg, gt_points
        self.T_true_td: np.ndarray | None = None  # the true pose of O at the first detection
        self.completeness = np.inf
        self._last = (-1, 0.0)  # (P's version, its coverage)
        self._tracker = CoverageTracker(gt_points, cfg.tau)  # the steps before the last, from what changed

    def score(self, k: int, mapper, initialised: bool) -> float | None:
        """Coverage % after step ``k``, or None where this step is interpolated later."""
        last = k == self.cfg.steps - 1
        if self.T_true_td is None:
            return 0.0
        if not (k % self.cfg.curve_every == 0 or last or initialised):
            return None
        if not last and mapper.cloud.version == self._last[0]:
            return self._last[1]
        if last:
            cov, self.completeness = reconstruction_scores(mapper.cloud.points, mapper.T_world_origin, self.T_true_td,
                                                           self.gt, self.cfg.tau)
        else:
            cov = self._tracker.coverage(mapper.cloud, mapper.T_world_origin, self.T_true_td)
        self._last = (mapper.cloud.version, cov)
        return cov


class Recorder:
    """The episode's per-step records; ``result`` turns them into an EpisodeResult."""

    def __init__(self, n: int):
        self.n = n
        self.curve, self.scored = np.zeros(n), np.zeros(n, bool)
        self.detected, self.registered, self.mapping = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
        self.uncertainty, self.nis = np.full(n, np.nan), np.full(n, np.nan)
        self.agent = np.zeros((n, 3))
        self.T_true, self.T_est, self.T_meas = (
            np.zeros((n, 4, 4)),
            np.full((n, 4, 4), np.nan),
            np.full((n, 4, 4), np.nan),
        )
        self.actions = np.zeros(n - 1, np.int64)
        self.modes: list = []
        self.times = {k: np.zeros(n) for k in PARTS}
        # frames that saw the object: registered (``registered``), refused by reason, or not tried
        # while the track was lost (mapper.recover_every); and the voxels merged into P
        self.counts = {**{f"refused_{r}": 0 for r in REFUSALS}, "unregistered_lost": 0,
                       "new_points": 0}

    def record(self, k: int, obs, truth, step: PipelineStep, coverage: float | None) -> None:
        """What step ``k`` sensed and believed, and its score (None: not scored at this step)."""
        self.T_true[k] = truth.T_world_obj
        self.agent[k] = obs.agent.x, obs.agent.y, obs.agent.yaw
        self.detected[k], self.registered[k], self.mapping[k] = step.frame.detected, step.registered, step.mapping
        if step.registered:
            self.nis[k], self.T_meas[k] = step.nis, step.frame.T_world_obj
        self._count(step.frame)
        if step.state is not None:
            self.T_est[k], self.uncertainty[k] = step.state.T_world_obj, step.state.uncertainty
        if coverage is not None:
            self.curve[k], self.scored[k] = coverage, True

    def _count(self, f) -> None:
        c, reg = self.counts, f.registration
        c["new_points"] += f.new_voxels
        if reg is not None and not reg.ok:
            c[f"refused_{reg.decision.category}"] += 1
        elif reg is None and f.detected and not f.initialised:  # seen while lost and left untried
            c["unregistered_lost"] += 1

    def act(self, k: int, action: int | None, mode: str) -> None:
        if action is not None:
            self.actions[k] = action
        self.modes.append(mode)

    def time(self, k: int, **ms: float) -> None:
        for part, v in ms.items():
            self.times[part][k] = v

    def result(self, method: str, seed: int, scorer: Scorer, pipeline: Pipeline) -> EpisodeResult:
        _interpolate(self.curve, self.scored)
        mapper, n = pipeline.mapper, self.n
        points, colors = np.zeros((0, 3)), np.zeros((0, 3))
        if scorer.T_true_td is not None:
            points = to_truth_frame(mapper.cloud.points, mapper.T_world_origin, scorer.T_true_td)
            colors = mapper.cloud.colors
        return EpisodeResult(
            method=method, seed=seed, steps=n, coverage=float(self.curve[-1]),
            completeness_cm=float(scorer.completeness), auc=auc(self.curve, n), curve=self.curve,
            scored=self.scored, first_detection=mapper.first_step if mapper.first_step is not None else -1,
            detected=self.detected, registered=self.registered, modes=self.modes, actions=self.actions,
            agent_xy_yaw=self.agent, T_world_obj_true=self.T_true, T_world_obj_est=self.T_est,
            uncertainty=self.uncertainty, nis=self.nis, gate_mapping=self.mapping, times_ms=self.times,
            points=points, colors=colors, T_world_obj_meas=self.T_meas,
            measurement_r=tuple(float(v) for v in np.diag(pipeline.estimator.R)),
            nis_bound=float(pipeline.cfg.estimator.gate.nis_bound), registration=dict(self.counts))


@dataclasses.dataclass(frozen=True, kw_only=True)
class StepView:
    """One step as an observer (a recording) sees it, after the policy has acted and before the
    world moves on: what frame ``k`` sensed, what the pipeline made of it, what the policy chose."""

    k: int
    obs: object  # pz.sim.Observation: frame k
    truth: object  # pz.sim.Truth at frame k
    step: PipelineStep
    pipeline: Pipeline
    policy: Policy
    coverage: float | None  # % after this step where scored exactly (None where the curve interpolates)
    action: int | None  # the action that produces frame k + 1 (None at the last step)


def run_episode(world: World, policy: Policy, seed: int, cfg: EpisodeConfig = EpisodeConfig(),
                pipeline: PipelineConfig = PipelineConfig(), progress=None, watch=None,
                observers=()) -> EpisodeResult:
    """Run ``policy`` on ``world`` from ``seed`` for ``cfg.steps`` steps, the object followed by
    ``pipeline``; ``progress()`` is called after each step if given, and ``watch(k, step,
    pipeline)`` after the pipeline has taken frame ``k`` and before the policy acts on it (a
    probe that reads the model and the world as the policy sees them; it must change neither).

    Each of ``observers`` (a recording: ``viz.recording``, ``viz.video``) gets ``start(world, policy)``, then
    ``step(StepView)`` every step and ``end(result)``; they only read, outside the step's timing,
    so an episode is the same with them and without (``tests/test_recording.py``)."""
    n = cfg.steps
    obs = world.reset(seed)
    policy.reset(PolicyContext(occupancy=world.scene.occupancy, agent=world.cfg.agent, camera=world.cfg.camera,
                               rng=np.random.default_rng(np.random.SeedSequence([seed, _POLICY_STREAM]))))
    pipe, rec, scorer = Pipeline(pipeline), Recorder(n), Scorer(cfg, world.truth().gt_points)
    for o in observers:
        o.start(world, policy)
    try:
        for k in range(n):
            truth = world.truth()
            step = pipe.step(obs, truth.T_world_obj if pipe.mapper.oracle else None)  # the diagnostic's truth only
            if step.frame.initialised:
                scorer.T_true_td = truth.T_world_obj
            if watch is not None:
                watch(k, step, pipe)
            t0 = time.perf_counter()
            coverage = scorer.score(k, pipe.mapper, step.frame.initialised)
            rec.record(k, obs, truth, step, coverage)
            t1 = time.perf_counter()
            action = None
            if k < n - 1:
                forecast = pipe.estimator.predict_ahead if step.state is not None else None
                action = int(policy.act(PolicyInput(
                    obs=obs, detected=step.frame.detected, registered=step.registered, estimate=step.state,
                    mapping=step.mapping, forecast=forecast, model=pipe.mapper.model,
                    object_radius=pipe.object_radius())))
            rec.act(k, action, policy.mode)
            t2 = time.perf_counter()
            if observers:
                view = StepView(k=k, obs=obs, truth=truth, step=step, pipeline=pipe, policy=policy, coverage=coverage,
                                action=action)
                for o in observers:
                    o.step(view)
            t_sim = time.perf_counter()  # the observers' time is no part's
            if action is not None:
                obs = world.step(action)
            t3 = time.perf_counter()
            rec.time(k, mapper=step.mapper_ms, estimator=step.estimator_ms, scoring=1e3 * (t1 - t0),
                     policy=1e3 * (t2 - t1), sim=1e3 * (t3 - t_sim))
            if progress is not None:
                progress()
    except BaseException:  # Ctrl-C, SIGTERM, an error: each recording closes what it holds and says so
        for o in observers:
            if hasattr(o, "abort"):
                o.abort()
        raise
    result = rec.result(policy.name, seed, scorer, pipe)
    for o in observers:
        o.end(result)
    return result



def _interpolate(curve: np.ndarray, scored: np.ndarray) -> None:
    """Fill the unscored steps of ``curve`` in place, linearly between the scored ones."""
    k = np.flatnonzero(scored)
    if len(k) < len(curve):
        curve[:] = np.interp(np.arange(len(curve)), k, curve[k])
