"""One step of the perception-to-belief pipeline: mapper, estimator and gate on one frame.

The estimator predicts (once the object frame O exists) and its prediction guides the
mapper's registration; the estimator then starts (first detection) or is corrected (a pose
measurement), and the gate reads U = tr(P) and the NIS. No loops and no I/O here: the
episode (``pz.episode``) owns the loop, the clock and the records.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from graphs import EstimatorConfig, ModeGate, ObjectState, make_estimator

from .mapper import MapperConfig, MapperStep, ObjectMapper


@dataclasses.dataclass(frozen=True, kw_only=True)
class PipelineConfig:
    """The object model and the estimator (with its gate) that follow one object."""

    mapper: MapperConfig = MapperConfig()
    estimator: EstimatorConfig = EstimatorConfig()


@dataclasses.dataclass(frozen=True, kw_only=True)
class PipelineStep:
    """What one frame did to the model and to the belief about the object's motion."""

    frame: MapperStep  # the mapper's step (detection, registration, merge, model update)
    registered: bool  # a pose measurement went to the estimator (registered against P; not the first detection)
    state: ObjectState | None  # the estimate after this frame (None before the first detection)
    nis: float  # the measurement's NIS (NaN without one)
    mapping: bool  # the gate's verdict after this frame: confident enough for Mapping Mode
    mapper_ms: float
    estimator_ms: float  # predict, initialise or update, and the gate


class Pipeline:
    """Mapper, estimator and gate of one episode; ``step(obs)`` takes one frame."""

    def __init__(self, cfg: PipelineConfig = PipelineConfig()):
        self.cfg = cfg
        self.mapper = ObjectMapper(cfg.mapper)
        self.estimator = make_estimator(cfg.estimator)
        self.gate = ModeGate(cfg.estimator.gate)

    def step(self, obs, T_world_obj_true: np.ndarray | None = None) -> PipelineStep:
        """Frame ``obs`` (a ``pz.sim.Observation``) through the mapper and the estimator;
        ``T_world_obj_true``, the object's true pose, only for the oracle registration (``pz.mapper``)."""
        mapper, est = self.mapper, self.estimator
        t0 = time.perf_counter()
        pred = None
        if mapper.initialised:
            est.predict()
            pred = est.state().T_world_obj
        t1 = time.perf_counter()
        s = mapper.step(obs.step, obs.rgb, obs.depth, obs.mask, obs.K, obs.T_world_cam, pred, T_world_obj_true)
        t2 = time.perf_counter()
        registered = s.T_world_obj is not None and not s.initialised
        nis = math.nan
        if s.initialised:
            est.initialise(mapper.T_world_origin)
        elif registered:
            est.update(s.T_world_obj)
            nis = float(est.last.nis)
        state, mapping = None, False
        if mapper.initialised:
            state = est.state()
            mapping = self.gate.step(state.uncertainty, None if np.isnan(nis) else nis).mapping
        t3 = time.perf_counter()
        return PipelineStep(frame=s, registered=registered, state=state, nis=nis, mapping=mapping,
                            mapper_ms=1e3 * (t2 - t1), estimator_ms=1e3 * ((t1 - t0) + (t3 - t2)))

    def object_radius(self) -> float:
        """The largest horizontal distance of P's points from O's origin (0 before P exists)."""
        p = self.mapper.cloud.points
        return float(np.hypot(p[:, 0], p[:, 1]).max()) if len(p) else 0.0
