"""Registration accuracy on simulator sequences in which a scripted agent keeps the object in view.

Each sequence is rendered once and fed to several mappers (one per registration set-up), each
with its own EKF whose prediction is the registration's initial guess, as in the pipeline.
Errors are against ground truth carried through the fixed offset between the true object
frame and the frame O chosen at the first detection: the error at step k is that of
T_world_obj measured against T_world_obj_true(k) X, X = T_world_obj_true(t_d)^-1 T_world_O(t_d).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from bench.sequences import follow_action
from graphs import EstimatorConfig
from pz.geometry import pose_error
from pz.mapper import MapperConfig
from pz.pipeline import Pipeline, PipelineConfig
from pz.registration import RegistrationConfig
from pz.sim import CameraConfig, MotionConfig, SimConfig, World


@dataclasses.dataclass(kw_only=True)
class SequenceResult:
    """One registration set-up on one sequence."""

    label: str
    measured: int  # steps with a measurement
    failed: int  # steps with a detection but no measurement
    undetected: int  # steps without a detection (after the first)
    rot_err_deg: list  # per measured step
    trans_err_mm: list
    drift_deg: float  # error at the last measured step at or before the sequence's end
    drift_mm: float
    ms: list  # registration ms per measured step
    coarse_ms: list
    fine_ms: list
    prepare_ms: list
    mapper_ms: list  # whole mapper step (perception, registration, merge)
    target_ms: list  # rebuilding the registration target (part of mapper_ms)
    steps: list = dataclasses.field(default_factory=list)  # the step of each measurement
    rechecked: int = 0  # measured steps whose result fitted so much worse than the recent ones that the search ran
    refusals: dict = dataclasses.field(default_factory=dict)  # failed steps by reason (pz.registration.REFUSALS)

    @property
    def drift_step(self) -> int:
        """The step the drift was taken at (-1: nothing measured)."""
        return self.steps[-1] if self.steps else -1


@dataclasses.dataclass(kw_only=True)
class ProbeResult:
    """A coarse stage asked, now and then, to register a frame with no initial guess."""

    label: str
    tries: int = 0
    right: int = 0  # passed the success test within 2 deg and 2 cm of the tracked pose
    wrong: int = 0  # passed it farther off: a wrong measurement
    refused: int = 0  # failed the success test
    ms: list = dataclasses.field(default_factory=list)


@dataclasses.dataclass(kw_only=True)
class LostProbeResult:
    """Frames registered as a lost track's would be: the first set-up's track cut ``gap`` steps
    before, the estimator's coasted prediction from then the only guess (``ObjectMapper.probe_lost``)."""

    gap: int
    tries: int = 0
    right: int = 0  # within 5 deg and 2 cm of the truth (the re-acquisition's wrong threshold)
    wrong: int = 0  # accepted farther off
    refused: int = 0
    refusals: dict = dataclasses.field(default_factory=dict)
    ms: list = dataclasses.field(default_factory=list)  # the registration's time, every try


def harness_estimator(meas_var: float | None = None) -> EstimatorConfig:
    """The EKF whose prediction guides the registration in these harnesses: the paper's model,
    with the measurement noise R set to ``meas_var`` per axis if given (None: the paper's R, 1e-3,
    about 1.8 deg / 3.2 cm; our registration is about 100 times better, docs/registration.md)."""
    cfg = EstimatorConfig()
    if meas_var is not None:
        model = dataclasses.replace(cfg.ekf.model, r=(meas_var,) * 6)
        cfg = dataclasses.replace(cfg, ekf=dataclasses.replace(cfg.ekf, model=model))
    return cfg


def harness(mapper: MapperConfig, meas_var: float | None = None) -> Pipeline:
    """A mapper followed by the harness's EKF, stepped one frame at a time as in an episode."""
    return Pipeline(PipelineConfig(mapper=mapper, estimator=harness_estimator(meas_var)))


def run_sequence(scene: str, obj: str, motion: str, setups: dict[str, RegistrationConfig], steps: int = 300,
                 seed: int = 0, size: int = 512, probes: dict[str, RegistrationConfig] | None = None,
                 probe_every: int = 25, meas_var: float | None = None, lost_every: int = 0, gap: int = 10,
                 progress=None) -> tuple[dict[str, SequenceResult], dict[str, ProbeResult]]:
    """Follow the object for ``steps`` steps; every set-up registers the same frames.

    Every ``probe_every`` steps each probe registers the frame with no guess against the first
    set-up's cloud, and is judged against that set-up's tracked pose. With ``lost_every`` > 0,
    every ``lost_every`` steps the first set-up's mapper also registers the frame as if its track
    had been lost ``gap`` steps before (its estimate then coasted to this step: the only guess;
    P as it is now), before the frame is tracked; judged against the truth, kept under the key
    ``"lost"`` of the probes' results."""
    from pz.perception import detect
    from pz.registration import Registrar

    probes = probes or {}
    probe_res = {k: ProbeResult(label=k) for k in probes}
    lost = LostProbeResult(gap=gap)
    pending: dict[int, tuple] = {}  # step -> (coasted T_world_obj, T_world_obj then)
    world = World(SimConfig(scene=scene, object=obj, motion=MotionConfig(kind=motion),
                            camera=CameraConfig(width=size, height=size)))
    obs = world.reset(seed)
    pipes = {k: harness(MapperConfig(registration=c, gaussian_model=False), meas_var) for k, c in setups.items()}
    mappers = {k: pipe.mapper for k, pipe in pipes.items()}
    X = {k: None for k in setups}
    res = {
        k: SequenceResult(
            label=k,
            measured=0,
            failed=0,
            undetected=0,
            rot_err_deg=[],
            trans_err_mm=[],
            drift_deg=math.nan,
            drift_mm=math.nan,
            ms=[],
            coarse_ms=[],
            fine_ms=[],
            prepare_ms=[],
            mapper_ms=[],
            target_ms=[],
        )
        for k in setups
    }
    first_key = next(iter(setups))
    for _ in range(steps):
        T_true = world.T_world_obj
        if obs.step in pending and X[first_key] is not None:
            T_pred, T_then = pending.pop(obs.step)
            reg = mappers[first_key].probe_lost(obs.depth, obs.rgb, obs.mask, obs.K, obs.T_world_cam, T_pred, T_then,
                                                gap)
            if reg is not None:
                lost.tries += 1
                lost.ms.append(reg.times.total_ms)
                if not reg.ok:
                    lost.refused += 1
                    why = reg.decision.category
                    lost.refusals[why] = lost.refusals.get(why, 0) + 1
                else:
                    T_meas = obs.T_world_cam @ np.linalg.inv(reg.T_obj_cam)
                    rot, trans = pose_error(T_meas, T_true @ X[first_key])
                    if rot <= 5.0 and trans <= 20.0:
                        lost.right += 1
                    else:
                        lost.wrong += 1
        for k, m in mappers.items():
            r = res[k]
            s = pipes[k].step(obs).frame
            if s.initialised:
                X[k] = np.linalg.inv(T_true) @ m.T_world_origin
                continue
            if X[k] is None:
                continue
            if s.T_world_obj is None:
                if s.detected:
                    r.failed += 1
                    why = s.registration.decision.category if s.registration is not None else "lost, not tried"
                    r.refusals[why] = r.refusals.get(why, 0) + 1
                else:
                    r.undetected += 1
                continue
            truth = T_true @ X[k]
            rot, trans = pose_error(s.T_world_obj, truth)
            r.measured += 1
            r.rot_err_deg.append(rot)
            r.trans_err_mm.append(trans)
            r.drift_deg, r.drift_mm = rot, trans
            r.steps.append(obs.step)
            r.rechecked += s.registration.rechecked
            t = s.registration.times
            r.ms.append(t.total_ms)
            r.coarse_ms.append(t.coarse_ms)
            r.fine_ms.append(t.fine_ms)
            r.prepare_ms.append(t.prepare_ms)
            r.mapper_ms.append(s.ms)
            r.target_ms.append(s.times.target_ms)
        first = next(iter(mappers.values()))
        if (
            probes
            and first.initialised
            and obs.step % probe_every == 0
            and first.last_measurement
            and first.last_measurement[0] == obs.step
        ):
            det = detect(obs.rgb, obs.depth, obs.mask, obs.K, first.cfg.perception)
            T_ref = np.linalg.inv(first.last_measurement[1]) @ obs.T_world_cam
            for k, c in probes.items():
                reg = Registrar(c)
                reg.set_target(first.cloud.points, first.cloud.colors)
                out = reg.register(det.points_cam, det.colors, None)
                p = probe_res[k]
                p.tries += 1
                p.ms.append(out.times.total_ms)
                if not out.ok:
                    p.refused += 1
                elif max(pose_error(out.T_obj_cam, T_ref)[0] / 2.0, pose_error(out.T_obj_cam, T_ref)[1] / 20.0) <= 1:
                    p.right += 1
                else:
                    p.wrong += 1
        first_pipe = pipes[first_key]
        if lost_every > 0 and (obs.step + gap) % lost_every == 0 and first_pipe.mapper.last_measurement \
                and first_pipe.mapper.last_measurement[0] == obs.step:
            f = first_pipe.estimator.predict_ahead(gap)
            pending[obs.step + gap] = (f.T_world_obj[-1], first_pipe.mapper.last_measurement[1])
        obs = world.step(follow_action(world))
        if progress is not None:
            progress()
    if lost_every > 0:
        probe_res["lost"] = lost
    return res, probe_res


@dataclasses.dataclass(kw_only=True)
class OrbitResult:
    """A standing object captured from all around."""

    object: str
    coverage_pct: float  # at tau = 1 cm, P against the GT in the true object frame
    completeness_cm: float
    steps: int
    measured: int
    failed: int
    voxels: int
    rot_err_deg: list = dataclasses.field(default_factory=list)  # per measurement, against truth
    trans_err_mm: list = dataclasses.field(default_factory=list)
    reasons: list = dataclasses.field(default_factory=list)  # of the failed registrations


def run_orbit(scene: str, obj: str, radius: float = 1.5, seed: int = 0, size: int = 512, max_steps: int = 900,
              out: str | None = None, meas_var: float | None = None, progress=None) -> OrbitResult:
    """The scripted orbit around a standing object, with the pipeline's mapper and EKF; coverage of P.

    The episode is the first from ``seed`` on whose circle every waypoint is free (an object
    placed against a wall cannot be seen from all around)."""
    from bench.sequences import Orbit
    from pz.metrics import completeness_cm, coverage, to_truth_frame

    world = World(SimConfig(scene=scene, object=obj, motion=MotionConfig(kind="sg", go_steps=0, stop_steps=10**9),
                            camera=CameraConfig(width=size, height=size)))
    for tried in range(seed, seed + 200):
        obs = world.reset(tried)
        if Orbit(world, radius).all_free(world):
            break
    else:
        raise RuntimeError(f"no episode in {scene!r} leaves a free circle of {radius} m around the object")
    pipe = harness(MapperConfig(gaussian_model=False), meas_var)
    mapper = pipe.mapper
    orbit = Orbit(world, radius)
    T_true_td = None
    measured = failed = steps = 0
    errs, reasons = [], []
    while not orbit.done and steps < max_steps:
        s = pipe.step(obs).frame
        if s.initialised:
            T_true_td = world.T_world_obj
        elif s.T_world_obj is not None:
            measured += 1
            errs.append(pose_error(s.T_world_obj, world.T_world_obj @ np.linalg.inv(T_true_td) @ mapper.T_world_origin))
        elif s.detected:
            failed += 1
            reasons.append(s.registration.reason if s.registration else "")
        obs = world.step(orbit.action(world, obs.collided))
        steps += 1
        if progress is not None:
            progress()
    if T_true_td is None:
        return OrbitResult(
            object=obj, coverage_pct=0.0, completeness_cm=math.inf, steps=steps, measured=0, failed=0, voxels=0
        )
    rec = to_truth_frame(mapper.cloud.points, mapper.T_world_origin, T_true_td)
    gt = world.target.gt_points
    if out:
        from pz.export import export_capture

        export_capture(f"{out}/orbit_{obj}", mapper)
    rot, trans = (list(e) for e in zip(*errs)) if errs else ([], [])
    return OrbitResult(
        object=obj,
        coverage_pct=coverage(gt, rec),
        completeness_cm=completeness_cm(gt, rec),
        steps=steps,
        measured=measured,
        failed=failed,
        voxels=len(mapper.cloud),
        rot_err_deg=rot,
        trans_err_mm=trans,
        reasons=reasons,
    )


@dataclasses.dataclass(kw_only=True)
class MappingResult:
    """The Gaussian model on a followed sequence, judged on held-out frames."""

    object: str
    motion: str
    psnr_db: list  # inside the mask, per held-out frame
    iou: list  # silhouette (alpha >= 0.5) against the mask
    model_ms: list  # per registered step
    parts_ms: dict  # name -> list of ms
    gaussians: int
    keyframes_used: list


def run_mapping(scene: str, obj: str, motion: str, steps: int = 60, hold_every: int = 10, seed: int = 0,
                size: int = 512, iterations: int | None = None, out: str | None = None,
                meas_var: float | None = None, progress=None) -> MappingResult:
    """Follow the object with the full mapper; every ``hold_every``-th frame is held out (never
    mapped) and rendered from its true pose at the end."""
    from pz.gsmodel import GaussianModelConfig

    world = World(SimConfig(scene=scene, object=obj, motion=MotionConfig(kind=motion),
                            camera=CameraConfig(width=size, height=size)))
    obs = world.reset(seed)
    gcfg = GaussianModelConfig() if iterations is None else GaussianModelConfig(iterations=iterations)
    pipe = harness(MapperConfig(gaussians=gcfg), meas_var)
    mapper = pipe.mapper
    X = None
    held, model_ms, parts, used = [], [], {}, []
    for k in range(steps):
        if X is not None and k % hold_every == hold_every // 2:
            pipe.estimator.predict()  # the object moves on while the frame is held out
            if obs.mask.sum() >= 300:
                held.append((obs, np.linalg.inv(world.T_world_obj @ X) @ obs.T_world_cam))
        else:
            s = pipe.step(obs).frame
            if s.initialised:
                X = np.linalg.inv(world.T_world_obj) @ mapper.T_world_origin
            if s.model is not None:
                model_ms.append(s.times.model_ms)
                used.append(s.model.keyframes_used)
                for name, t in s.model.times_ms.items():
                    parts.setdefault(name, []).append(t)
        obs = world.step(follow_action(world))
        if progress is not None:
            progress()
    psnr, iou, pictures = [], [], []
    for o, T in held:
        r = mapper.model.render_view(o.K, T, o.rgb.shape[1], o.rgb.shape[0])
        m = o.mask
        mse = float(np.mean((r.rgb[m] - o.rgb[m] / 255.0) ** 2))
        psnr.append(10 * math.log10(1.0 / max(mse, 1e-12)))
        sil = r.alpha >= 0.5
        iou.append(float((sil & m).sum() / max((sil | m).sum(), 1)))
        pictures.append((o.rgb, r.rgb, m))
    if out:
        _save_mapping_pictures(f"{out}/mapping_{obj}_{motion}.png", pictures)
        from pz.export import export_capture

        export_capture(f"{out}/mapping_{obj}_{motion}", mapper)
    return MappingResult(
        object=obj,
        motion=motion,
        psnr_db=psnr,
        iou=iou,
        model_ms=model_ms,
        parts_ms=parts,
        gaussians=len(mapper.model),
        keyframes_used=used,
    )


def _save_mapping_pictures(path: str, pictures) -> None:
    """Held-out frames (cropped to the object) beside the model's renders, one row each."""
    import pathlib

    import cv2

    from pz.gsmodel import crop_box

    rows = []
    for rgb, rend, mask in pictures[:4]:
        x0, y0, x1, y1 = crop_box(mask, 16)
        a = cv2.resize(rgb[y0:y1, x0:x1], (192, 192), interpolation=cv2.INTER_NEAREST)
        b = cv2.resize((np.clip(rend[y0:y1, x0:x1], 0, 1) * 255).astype(np.uint8), (192, 192),
                       interpolation=cv2.INTER_NEAREST)
        rows.append(np.hstack([a, b]))
    if rows:
        pathlib.Path(path).parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(path, cv2.cvtColor(np.vstack(rows), cv2.COLOR_RGB2BGR))
