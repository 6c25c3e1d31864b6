"""A video of an episode: the camera's RGB beside a top-down view of the scene with the agent,
the object (true and estimated), their paths and the current plan; an observer of
``pz.episode.run_episode`` like ``viz.recording.RerunRecorder``. MP4 through OpenCV, GIF
through Pillow (both already installed with the stack)."""

from __future__ import annotations

import pathlib
import sys

import numpy as np

from pz.config import ConfigError

from . import AGENT, OBJECT_ESTIMATE, OBJECT_TRUE, PLAN

FORMATS = (".mp4", ".gif")


class VideoRecorder:
    """Writes one frame per step to ``path`` (.mp4 or .gif) at ``fps``."""

    def __init__(self, path: str | pathlib.Path, fps: float = 10.0):
        self.path = pathlib.Path(path)
        if self.path.suffix.lower() not in FORMATS:
            raise ConfigError(f"--video {self.path}: the file must end in {' or '.join(FORMATS)}")
        if self.path.is_dir():
            raise ConfigError(f"--video {self.path} is a folder; it must name a file")
        if not fps > 0:
            raise ConfigError(f"the video's frame rate must be positive, got {fps}")
        self.fps = fps
        self._writer = None
        self._gif: list = []
        self.frames = 0
        self._agent, self._true, self._est = [], [], []

    def start(self, world, policy) -> None:
        import cv2

        from pz.sim.topdown import topdown_image

        img, self._extent = topdown_image(world.scene, resolution=0.02)
        h = world.cfg.camera.height  # the map scaled to the image's height
        self._map = cv2.resize(img, (max(1, round(img.shape[1] * h / img.shape[0])), h), interpolation=cv2.INTER_AREA)
        self._footprint = world.footprint_world

    def _px(self, xy) -> np.ndarray:
        """Pixel (column, row) in the scaled map of world points [N, 2]."""
        x0, x1, y0, y1 = self._extent
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        w, h = self._map.shape[1], self._map.shape[0]
        col = (xy[:, 0] - x0) / (x1 - x0) * w
        row = (y1 - xy[:, 1]) / (y1 - y0) * h
        return np.round(np.column_stack([col, row])).astype(np.int32)

    def step(self, v) -> None:
        import cv2

        obs = v.obs
        m = self._map.copy()
        a = obs.agent
        self._agent.append((a.x, a.y))
        Tt = v.truth.T_world_obj
        self._true.append(Tt[:2, 3].copy())
        if v.step.state is not None:
            self._est.append(v.step.state.T_world_obj[:2, 3].copy())
        yaw = float(np.arctan2(Tt[1, 0], Tt[0, 0]))
        cv2.polylines(m, [self._px(self._footprint(Tt[0, 3], Tt[1, 3], yaw))], True, OBJECT_TRUE, 2)
        for pts, colour in ((self._true, OBJECT_TRUE), (self._est, OBJECT_ESTIMATE), (self._agent, AGENT)):
            if len(pts) > 1:
                cv2.polylines(m, [self._px(pts)], False, colour, 2)
        plan = getattr(v.policy, "plan", None)
        if v.policy.mode == "mapping" and plan is not None:
            path = np.array([(a.x, a.y), *plan.waypoints])
            cv2.polylines(m, [self._px(path)], False, PLAN, 2)
            cv2.circle(m, tuple(self._px(plan.goal[:2])[0]), 6, PLAN, 2)
        c = tuple(self._px((a.x, a.y))[0])
        cv2.circle(m, c, 7, AGENT, -1)
        tip = self._px((a.x + 0.4 * np.cos(a.yaw), a.y + 0.4 * np.sin(a.yaw)))[0]
        cv2.line(m, c, tuple(tip), AGENT, 2)
        frame = np.hstack([obs.rgb, m])
        cov = "" if v.coverage is None else f"  coverage {v.coverage:.1f} %"
        cv2.putText(frame, f"step {v.k}  {v.policy.mode}{cov}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.55,
                    (255, 255, 255), 2, cv2.LINE_AA)
        self._write(frame)

    def _write(self, frame: np.ndarray) -> None:
        import cv2

        h, w = frame.shape[:2]
        frame = frame[: h - h % 2, : w - w % 2]  # even sizes, as video codecs want
        if self.path.suffix.lower() == ".gif":
            self._gif.append(frame)
        else:
            if self._writer is None:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"), self.fps,
                                               (frame.shape[1], frame.shape[0]))
                if not self._writer.isOpened():
                    raise OSError(f"OpenCV cannot write {self.path}")
            self._writer.write(np.ascontiguousarray(frame[..., ::-1]))
        self.frames += 1

    def abort(self) -> None:
        """The episode stopped early: the video of the steps so far is written whole, and said so."""
        if self.frames:
            self.end(None)
            print(f"kept the video of the {self.frames} steps recorded: {self.path}", file=sys.stderr)

    def end(self, result) -> None:
        if self._writer is not None:
            self._writer.release()
            self._writer = None
        if self._gif:
            from PIL import Image

            self.path.parent.mkdir(parents=True, exist_ok=True)
            first, *rest = [Image.fromarray(f) for f in self._gif]
            first.save(self.path, save_all=True, append_images=rest, duration=round(1000 / self.fps), loop=0)
            self._gif = []
