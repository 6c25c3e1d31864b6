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

import numpy as np

from graphs import EstimatorConfig, ModeGate, make_estimator

from .config import ConfigError
from .mapper import MapperConfig, MapperStep, ObjectMapper
from .metrics import auc, measurement_noise, reconstruction_scores, to_truth_frame, tracking_rmse
from .policies import Policy, PolicyContext, PolicyInput
from .sim import World

_POLICY_STREAM = 0x706F6C  # the policy's stream of an episode's seed, apart from the world's


@dataclasses.dataclass(frozen=True)
class EpisodeConfig:
    """The step budget, the pipeline's pieces and how the episode is scored."""

    steps: int = 500
    mapper: MapperConfig = MapperConfig()
    estimator: EstimatorConfig = EstimatorConfig()
    tau: float = 0.01  # coverage threshold, metres
    curve_every: int = 1  # score the reconstruction exactly every this many steps

    def __post_init__(self):
        if self.steps < 2:
            raise ConfigError(f"episode.steps must be at least 2, got {self.steps}")
        if self.curve_every < 1:
            raise ConfigError(f"episode.curve_every must be at least 1, got {self.curve_every}")
        if not self.tau > 0:
            raise ConfigError(f"episode.tau must be positive, got {self.tau}")


@dataclasses.dataclass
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
            "ms_per_step": {k: float(np.mean(v)) for k, v in self.times_ms.items()},
        }

    def noise_summary(self) -> dict:
        """The measurements against the truth and R (``pz.metrics.measurement_noise``), and the
        NIS: its median over the measurements and the share of them below 0.5 (the paper's
        tau_n) and below the gate's bound."""
        if self.T_world_obj_meas is None or self.first_detection < 0:
            return {}
        out = measurement_noise(self.T_world_obj_meas, self.T_world_obj_true, self.T_world_obj_est[self.first_detection],
                                self.first_detection, np.asarray(self.measurement_r))
        nis = self.nis[np.isfinite(self.nis)]
        out["nis_median"] = float(np.median(nis)) if len(nis) else float("nan")
        out["nis_below_0_5"] = float(np.mean(nis < 0.5)) if len(nis) else float("nan")
        out["nis_below_bound"] = float(np.mean(nis < self.nis_bound)) if len(nis) else float("nan")
        return out


def tracked_step(mapper: ObjectMapper, est, obs) -> MapperStep:
    """One frame through the pipeline: the estimator predicts (once O exists) and its prediction
    guides the mapper's registration; then the estimator starts (first detection) or is
    corrected (a measurement; its innovation is then ``est.last``)."""
    pred = None
    if mapper.initialised:
        est.predict()
        pred = est.state().T_world_obj
    s = mapper.step(obs.step, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam, pred)
    if s.initialised:
        est.initialise(mapper.T_world_origin)
    elif s.T_world_obj is not None:
        est.update(s.T_world_obj)
    return s


def run_episode(world: World, policy: Policy, seed: int, cfg: EpisodeConfig = EpisodeConfig(),
                progress=None) -> EpisodeResult:
    """Run ``policy`` on ``world`` from ``seed`` for ``cfg.steps`` steps; ``progress()`` is
    called after each step if given."""
    n = cfg.steps
    obs = world.reset(seed)
    policy.reset(PolicyContext(world.scene.occupancy, world.cfg.agent, world.cfg.camera,
                               np.random.default_rng(np.random.SeedSequence([seed, _POLICY_STREAM]))))
    mapper = ObjectMapper(cfg.mapper)
    est = make_estimator(cfg.estimator)
    gate = ModeGate(cfg.estimator.gate)
    gt = world.truth().gt_points
    curve = np.zeros(n)
    scored = np.zeros(n, bool)
    detected, registered, gate_mapping = np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool)
    uncertainty, nis = np.full(n, np.nan), np.full(n, np.nan)
    agent = np.zeros((n, 3))
    T_true, T_est, T_meas = np.zeros((n, 4, 4)), np.full((n, 4, 4), np.nan), np.full((n, 4, 4), np.nan)
    actions = np.zeros(n - 1, np.int64)
    modes = []
    times = {k: np.zeros(n) for k in ("sim", "mapper", "estimator", "scoring", "policy")}
    T_true_td = None
    completeness = np.inf
    last_score = (-1, 0.0)  # (P's version, its coverage): P unchanged since, the same coverage
    for k in range(n):
        truth = world.truth()
        T_true[k] = truth.T_world_obj
        agent[k] = obs.agent.x, obs.agent.y, obs.agent.yaw
        t0 = time.perf_counter()
        s = tracked_step(mapper, est, obs)
        registered[k] = s.T_world_obj is not None and not s.initialised
        if s.initialised:
            T_true_td = truth.T_world_obj
        elif registered[k]:
            nis[k] = est.last.nis
            T_meas[k] = s.T_world_obj
        if mapper.initialised:
            state = est.state()
            T_est[k] = state.T_world_obj
            uncertainty[k] = state.uncertainty
            gate_mapping[k] = gate.step(uncertainty[k], None if np.isnan(nis[k]) else float(nis[k])).mapping
        else:
            state = None
        t3 = time.perf_counter()
        detected[k] = s.detected
        if T_true_td is not None and (k % cfg.curve_every == 0 or k == n - 1 or s.initialised):
            if k < n - 1 and mapper.cloud.version == last_score[0]:
                curve[k] = last_score[1]  # O and the truth at the first detection are fixed, so is P
            else:
                curve[k], comp = reconstruction_scores(mapper.cloud.points, mapper.T_world_origin, T_true_td, gt,
                                                       cfg.tau, completeness=k == n - 1)
                completeness = comp if k == n - 1 else completeness
                last_score = (mapper.cloud.version, curve[k])
            scored[k] = True
        elif T_true_td is None:
            scored[k] = True  # exactly 0 before the first detection
        t4 = time.perf_counter()
        if k < n - 1:
            actions[k] = int(policy.act(PolicyInput(
                obs, s.detected, bool(registered[k]), state, bool(gate_mapping[k]),
                est.predict_ahead if state is not None else None, mapper.model, _footprint_radius(mapper))))
        modes.append(policy.mode)
        t5 = time.perf_counter()
        if k < n - 1:
            obs = world.step(actions[k])
        t6 = time.perf_counter()
        for name, dt in (("estimator", (t3 - t0) - 1e-3 * s.ms), ("mapper", 1e-3 * s.ms), ("scoring", t4 - t3),
                         ("policy", t5 - t4), ("sim", t6 - t5)):
            times[name][k] = 1e3 * dt
        if progress is not None:
            progress()
    _interpolate(curve, scored)
    points, colors = np.zeros((0, 3)), np.zeros((0, 3))
    if T_true_td is not None:
        points, colors = to_truth_frame(mapper.cloud.points, mapper.T_world_origin, T_true_td), mapper.cloud.colors
    return EpisodeResult(policy.name, seed, n, float(curve[-1]), float(completeness), auc(curve, n), curve, scored,
                         mapper.first_step if mapper.first_step is not None else -1, detected, registered, modes,
                         actions, agent, T_true, T_est, uncertainty, nis, gate_mapping, times, points, colors,
                         T_meas, tuple(float(v) for v in np.diag(est.R)), float(cfg.estimator.gate.nis_bound))


def _footprint_radius(mapper: ObjectMapper) -> float:
    """The largest horizontal distance of P's points from O's origin (0 before P exists)."""
    p = mapper.cloud.points
    return float(np.hypot(p[:, 0], p[:, 1]).max()) if len(p) else 0.0


def _interpolate(curve: np.ndarray, scored: np.ndarray) -> None:
    """Fill the unscored steps of ``curve`` in place, linearly between the scored ones."""
    k = np.flatnonzero(scored)
    if len(k) < len(curve):
        curve[:] = np.interp(np.arange(len(curve)), k, curve[k])
