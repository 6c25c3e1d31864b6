"""A Rerun recording of an episode: an observer of ``pz.episode.run_episode`` (``start``,
``step``, ``end``) that logs each step on the ``step`` timeline.

What it logs, by entity path (docs/recording.md has the list with what each shows):

- ``world``: z up; ``world/scene/map`` the scene seen from above, as a textured quad on the floor
- ``world/camera`` the camera's pose and pinhole; ``world/camera/rgb``, ``/depth``, ``/mask``
- ``world/agent`` the agent's position; ``world/trajectory/agent``, ``/object_true`` and
  ``/object_estimate`` the three paths so far
- ``world/object/true`` the object's true pose; ``world/object/true/gt`` the ground-truth points
  (a layer to toggle, hidden at first)
- ``world/object/estimate`` the estimator's pose of O, ``.../covariance`` its 2-sigma position
  ellipsoid, ``.../P`` the point cloud P in O, ``.../gaussians`` the Gaussian model's centres (coloured,
  as large as their mean scale); ``world/object/forecast`` the estimate's forecast over the horizon
- ``world/plan/candidates_eig``, ``/candidates_b`` (Paparazzo), ``/candidates`` (RIS: feasible or
  not), ``/chosen``, ``/path`` (the OMPL path), ``/waypoints`` (still to reach)
- ``registration`` the registration's outcome and reason as a text log; ``plots/...``: coverage,
  the gate's U and NIS, its verdict and the policy's mode, the registration's fitness and RMSE

The recording only reads what the episode hands out; ``tests/test_recording.py`` holds the
episode to the same numbers with and without it.
"""

from __future__ import annotations

import os
import pathlib
import sys

import numpy as np

from pz.config import ConfigError
from pz.planning import PlannerConfig

from . import AGENT, FORECAST, OBJECT_ESTIMATE, OBJECT_TRUE, PLAN, WAYPOINTS


def _rerun():
    try:
        import rerun as rr
    except ImportError as err:  # an optional extra
        raise ConfigError("recording needs rerun-sdk: pip install -e '.[viz]' (make setup installs it)") from err
    return rr


def _rgb(values: np.ndarray, lo: float | None = None, hi: float | None = None, cmap: str = "viridis") -> np.ndarray:
    """uint8 [N, 3] colours of ``values`` [N] on a matplotlib colour map (non-finite: grey)."""
    from matplotlib import colormaps

    v = np.asarray(values, np.float64)
    ok = np.isfinite(v)
    out = np.full((len(v), 3), 90, np.uint8)
    if ok.any():
        lo = float(v[ok].min()) if lo is None else lo
        hi = float(v[ok].max()) if hi is None else hi
        t = (v[ok] - lo) / (hi - lo) if hi > lo else np.zeros(ok.sum())
        out[ok] = (255 * colormaps[cmap](np.clip(t, 0, 1))[:, :3]).astype(np.uint8)
    return out


def _png(img: np.ndarray) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".png", img)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


class RerunRecorder:
    """Logs an episode to ``path`` (an .rrd file), or to a viewer it spawns (``spawn``).

    ``cloud_every``: P and the Gaussian model are logged every this many steps where they
    changed (and at the last step): P is logged whole each time, so every step would make a 500
    step episode's recording hundreds of megabytes. ``jpeg_quality``: the RGB images'."""

    def __init__(self, path: str | pathlib.Path | None = None, spawn: bool = False, name: str = "episode",
                 cloud_every: int = 5, jpeg_quality: int = 85):
        if path is None and not spawn:
            raise ConfigError("a recording needs a file (--rerun FILE.rrd) or a viewer (--rerun-spawn)")
        if cloud_every < 1:
            raise ConfigError(f"cloud_every must be at least 1, got {cloud_every}")
        if spawn and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ConfigError("--rerun-spawn opens a native viewer, and there is no display here: save the recording "
                              "with --rerun FILE.rrd and open it where there is one (rerun FILE.rrd), or take a "
                              "picture of it with python -m viz.screenshot")
        rr = self.rr = _rerun()
        self.rec = rr.RecordingStream("paparazzo", recording_id=name)
        sinks = []
        if path is not None:
            path = pathlib.Path(path)
            if path.is_dir():
                raise ConfigError(f"--rerun {path} is a folder; it must name a file (e.g. episode.rrd)")
            path.parent.mkdir(parents=True, exist_ok=True)
            sinks.append(rr.FileSink(str(path)))
        if spawn:  # a native viewer, streamed to (and the file written as well, where one is named)
            self.rec.spawn(connect=False)
            sinks.append(rr.GrpcSink())
        self.rec.set_sinks(*sinks)
        self.path = path
        self.cloud_every, self.jpeg_quality = cloud_every, jpeg_quality
        self._agent, self._true, self._est = [], [], []
        self._cloud_version = -1
        self._planned = False
        self._last = None  # the latest StepView: end() logs the final P from it

    # -- the observer

    def start(self, world, policy) -> None:
        rr, rec = self.rr, self.rec
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self._log_map(world)
        truth = world.truth()
        rec.send_blueprint(self.blueprint(truth.T_world_obj[:2, 3], world.agent.xy))
        rec.log("world/object/true/gt", rr.Points3D(truth.gt_points, colors=truth.gt_colors, radii=0.002),
                static=True)
        cam = world.cfg.camera
        rec.log("world/camera", rr.Pinhole(image_from_camera=cam.K, width=cam.width, height=cam.height,
                                           camera_xyz=rr.ViewCoordinates.RDF, image_plane_distance=0.3), static=True)
        self._horizon = getattr(getattr(policy, "cfg", None), "horizon", PlannerConfig().horizon)

    def blueprint(self, object_xy=None, agent_xy=None):
        """The viewer's layout: the 3D scene large, seen from above and behind the agent's start
        and following the object, the camera's images and the time series beside it, the ground
        truth hidden until toggled on."""
        import rerun.blueprint as rrb

        images = rrb.Horizontal(*(rrb.Spatial2DView(origin="/world/camera", contents=f"$origin/{name}", name=name)
                                  for name in ("rgb", "depth", "mask")))
        plots = rrb.Tabs(rrb.TimeSeriesView(origin="/plots/coverage", name="coverage %"),
                         rrb.TimeSeriesView(origin="/plots/gate", name="gate: U, NIS, verdict"),
                         rrb.TimeSeriesView(origin="/plots/mode", name="mode (1: Mapping)"),
                         rrb.TimeSeriesView(origin="/plots/registration", name="registration"),
                         rrb.TimeSeriesView(origin="/plots/P_points", name="points in P"))
        hidden = rrb.EntityBehavior(visible=False)  # toggled on in the viewer's blueprint panel
        # the depth image under the pinhole would also draw as a cloud of the whole room
        eye = None
        if object_xy is not None and agent_xy is not None:
            away = np.asarray(agent_xy, float) - object_xy
            away = away / (np.linalg.norm(away) or 1.0)
            eye = rrb.EyeControls3D(position=[*(object_xy + 4.5 * away), 4.0], look_target=[*object_xy, 0.3],
                                    eye_up=[0, 0, 1], tracking_entity="/world/object/true")
        world = rrb.Spatial3DView(origin="/world", name="world", eye_controls=eye,
                                  overrides={"/world/object/true/gt": hidden, "/world/camera/depth": hidden})
        right = rrb.Vertical(images, plots, rrb.TextLogView(origin="/registration", name="registration"),
                             row_shares=[2, 2, 1])
        return rrb.Blueprint(rrb.Horizontal(world, right, column_shares=[3, 2]), collapse_panels=True)

    def step(self, v) -> None:
        """One ``pz.episode.StepView``."""
        rr, rec = self.rr, self.rec
        self._last = v
        self.log_frame(v.k, v.obs, v.truth)
        s = v.step
        state = s.state
        if state is not None:
            T = state.T_world_obj
            rec.log("world/object/estimate", self._transform(T))
            self._trail("object_estimate", self._est, T[:3, 3], OBJECT_ESTIMATE, 0.008)
            rec.log("world/object/estimate/covariance", self._ellipsoid(state.P[3:6, 3:6]))
            fc = v.pipeline.estimator.predict_ahead(self._horizon).T_world_obj[:, :3, 3]
            rec.log("world/object/forecast", rr.LineStrips3D([np.vstack([T[:3, 3], fc])], radii=0.006,
                                                             colors=[FORECAST]))
            rec.log("plots/gate/U", rr.Scalars(state.uncertainty))
            self._log_model(v)
        if np.isfinite(s.nis):
            rec.log("plots/gate/nis", rr.Scalars(s.nis))
        rec.log("plots/gate/mapping", rr.Scalars(float(s.mapping)))
        rec.log("plots/mode", rr.Scalars(1.0 if v.policy.mode == "mapping" else 0.0))
        if v.coverage is not None:
            rec.log("plots/coverage", rr.Scalars(v.coverage))
        self._log_registration(s.frame)
        self._log_plan(v)

    def end(self, result) -> None:
        if self._last is not None and self._last.step.state is not None:
            self._log_model(self._last, final=True)
        self.rec.flush()

    def abort(self) -> None:
        """The episode stopped early: what was logged is flushed to the file, and said so."""
        self.rec.flush()
        if self.path is not None:
            print(f"kept the recording of the steps logged so far: {self.path}", file=sys.stderr)

    def close(self) -> None:
        self.rec.flush()
        self.rec.disconnect()

    # -- the parts

    def log_frame(self, k: int, obs, truth) -> None:
        """What the simulator shows at step ``k`` (the camera, the agent, the object's truth);
        ``pz.sim demo`` logs only this."""
        rr, rec = self.rr, self.rec
        rec.set_time("step", sequence=k)
        rec.log("world/camera", self._transform(obs.T_world_cam))
        rec.log("world/camera/rgb", rr.Image(obs.rgb).compress(jpeg_quality=self.jpeg_quality))
        depth_mm = np.clip(np.nan_to_num(obs.depth) * 1000.0, 0, 65535).astype(np.uint16)
        rec.log("world/camera/depth", rr.EncodedDepthImage(_png(depth_mm), media_type="image/png", meter=1000.0))
        rec.log("world/camera/mask", rr.EncodedImage(contents=_png(obs.mask.astype(np.uint8) * 255),
                                                     media_type="image/png"))
        a = (obs.agent.x, obs.agent.y, 0.02)
        rec.log("world/agent", rr.Points3D([a], radii=0.12, colors=[AGENT]))
        self._trail("agent", self._agent, a, AGENT, 0.01)
        rec.log("world/object/true", self._transform(truth.T_world_obj))
        self._trail("object_true", self._true, truth.T_world_obj[:3, 3], OBJECT_TRUE, 0.008)

    def _transform(self, T: np.ndarray):
        return self.rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3])

    def _trail(self, name: str, trail: list, point, colour, radius: float) -> None:
        """``point`` added to ``trail`` and the path so far logged as world/trajectory/NAME."""
        trail.append(np.array(point, np.float64))
        self.rec.log(f"world/trajectory/{name}", self.rr.LineStrips3D([np.array(trail)], radii=radius, colors=[colour]))

    def _log_map(self, world) -> None:
        from pz.sim.topdown import topdown_image

        img, (x0, x1, y0, y1) = topdown_image(world.scene, resolution=0.03)
        rr = self.rr
        # image row 0 is +y (the top of the picture)
        verts = np.array([[x0, y1, 0.0], [x1, y1, 0.0], [x1, y0, 0.0], [x0, y0, 0.0]])
        self.rec.log("world/scene/map", rr.Mesh3D(vertex_positions=verts, triangle_indices=[[0, 1, 2], [0, 2, 3]],
                                                  vertex_texcoords=[[0, 0], [1, 0], [1, 1], [0, 1]],
                                                  albedo_texture=img, vertex_normals=[[0, 0, 1.0]] * 4),
                     static=True)

    def _ellipsoid(self, cov: np.ndarray):
        """The 2-sigma ellipsoid of a position covariance [3, 3] in O's axes (the estimate's right
        perturbation is in the body frame)."""
        from scipy.spatial.transform import Rotation

        vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
        if np.linalg.det(vecs) < 0:
            vecs[:, 0] *= -1
        q = Rotation.from_matrix(vecs).as_quat()  # x, y, z, w: Rerun's order
        return self.rr.Ellipsoids3D(half_sizes=[2.0 * np.sqrt(np.clip(vals, 0, None))], quaternions=[q],
                                    colors=[OBJECT_ESTIMATE], fill_mode="MajorWireframe")

    def _log_model(self, v, final: bool = False) -> None:
        """P (and the Gaussian model) in O, placed by the estimate: a ghost shows as points off the
        truth. Where P changed, every ``cloud_every`` steps, at its first step and at the end."""
        mapper = v.pipeline.mapper
        if mapper.cloud.version == self._cloud_version:
            return
        if not (final or v.k % self.cloud_every == 0 or self._cloud_version < 0):
            return
        rr, rec = self.rr, self.rec
        self._cloud_version = mapper.cloud.version
        rec.log("world/object/estimate/P", rr.Points3D(mapper.cloud.points, colors=mapper.cloud.colors, radii=0.003))
        rec.log("plots/P_points", rr.Scalars(float(len(mapper.cloud.points))))
        model = mapper.model
        if model is not None and len(model):
            g = model.gaussians()
            # centres coloured, each as large as its mean scale: thousands of ellipsoids would
            # make the viewer crawl, on the software rasteriser above all
            rec.log("world/object/estimate/gaussians",
                    rr.Points3D(g.means, colors=g.rgb, radii=np.exp(g.log_scales).mean(1)))

    def _log_registration(self, f) -> None:
        rr, rec = self.rr, self.rec
        reg = f.registration
        if not f.detected:
            text, level = "not detected", "DEBUG"
        elif f.initialised:
            text, level = "first detection: the object frame O is fixed here", "INFO"
        elif reg is None:
            text, level = "lost: not tried this frame", "DEBUG"
        elif reg.ok:
            d = reg.decision
            text = (f"accepted from the {d.source}{' (strict)' if d.strict else ''}: fitness {d.fitness:.2f}, "
                    f"RMSE {1e3 * d.rmse:.2f} mm, overlap {d.overlap:.0%}")
            level = "INFO"
        else:
            text, level = f"refused ({reg.decision.category}): {reg.decision.detail}", "WARN"
        rec.log("registration", rr.TextLog(text, level=level))
        if reg is not None and reg.decision.source:
            rec.log("plots/registration/fitness", rr.Scalars(reg.decision.fitness))
            rec.log("plots/registration/rmse_mm", rr.Scalars(1e3 * reg.decision.rmse))

    def _log_plan(self, v) -> None:
        rr, rec = self.rr, self.rec
        policy = v.policy
        plan = getattr(policy, "last_plan", None)
        made = plan is not None and plan.step == v.k
        active = policy.mode == "mapping" and getattr(policy, "plan", None) is not None
        if not made and not active:
            if self._planned:  # back in Tracking Mode: the plan's entities go
                rec.log("world/plan", rr.Clear(recursive=True))
                self._planned = False
            return
        self._planned = True
        if made:
            self._log_candidates(plan)
        if active:
            wp = np.array(policy.plan.waypoints, np.float64).reshape(-1, 2)
            rec.log("world/plan/waypoints", rr.Points3D(np.column_stack([wp, np.full(len(wp), 0.04)]), radii=0.04,
                                                        colors=[WAYPOINTS]))

    def _log_candidates(self, plan) -> None:
        """A plan's candidate views at the chosen view's horizon step (the first where none was
        chosen), coloured by EIG and by -B (Paparazzo) or by feasibility (RIS); its choice and path."""
        rr, rec = self.rr, self.rec
        i = plan.chosen[0] if plan.chosen is not None else 0
        c = plan.candidates[i]
        pos = np.column_stack([c[:, :2], np.full(len(c), 0.05)])
        if "eig" in plan.scores:
            B = plan.scores["B"][i]
            rec.log("world/plan/candidates_eig", rr.Points3D(pos, colors=_rgb(plan.scores["eig"]), radii=0.05))
            rec.log("world/plan/candidates_b", rr.Points3D(pos + [0, 0, 0.1], radii=0.05, colors=_rgb(
                np.where(np.isfinite(B), -B, np.nan), cmap="plasma")))
        else:
            colors = np.where(plan.feasible[i][:, None], [[60, 200, 120]], [[120, 120, 120]]).astype(np.uint8)
            rec.log("world/plan/candidates", rr.Points3D(pos, radii=0.05, colors=colors))
        if plan.chosen is not None:
            g = c[plan.chosen[1]]
            rec.log("world/plan/chosen", rr.Arrows3D(origins=[[g[0], g[1], 0.05]], radii=0.03, colors=[PLAN],
                                                     vectors=[[0.4 * np.cos(g[2]), 0.4 * np.sin(g[2]), 0.0]]))
        if plan.path is not None:
            path = np.column_stack([plan.path, np.full(len(plan.path), 0.04)])
            rec.log("world/plan/path", rr.LineStrips3D([path], radii=0.015, colors=[PLAN]))
