"""The simulated world: a scene, a moving target and the agent, stepped by discrete actions.

``World.reset(seed)`` places agent and object as in the paper's protocol and returns the
first Observation; ``World.step(action)`` moves the agent (a forward step that would
collide is refused), then the object, then renders. One seed fixes the whole episode:
the placement, the object's random choices and the depth noise draw from separate
streams of that seed, so every policy meets the same episode. Ground truth lives apart
from what a policy sees, behind ``World.truth()``.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..config import ConfigError, Count, NonNegative, Positive, checked
from ..geometry import planar_pose
from .agent import Action, AgentConfig, AgentPose, CameraConfig, apply_action, camera_pose
from .mesh import MeshOptions
from .motion import MotionConfig, MotionState, ObjectMotion
from .objects import TargetObject, check_ground_truth, load_object
from .occupancy import point_polygon_distance
from .scenes import Scene, load_scene
from .sensor import DepthNoiseConfig, LightingConfig, RaycastRenderer, add_depth_noise


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class InitConfig:
    """Episode placement (the paper's protocol)."""

    distance_range: tuple[Positive, Positive] = (1.0, 2.5)  # object ahead of the agent, metres
    lateral_range: tuple[float, float] = (-0.5, 0.5)  # sideways offset of the object, metres
    agent_clearance: NonNegative = 0.15  # free margin around the agent's body at the start, metres
    max_tries: Count = 2000  # placement attempts before giving up

    def __post_init__(self):
        for name in ("distance_range", "lateral_range"):
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ConfigError(f"sim.init.{name} must be ordered (low, high), got {[lo, hi]}")


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class SimConfig:
    """Everything that defines a simulated episode except its seed."""

    scene: str = "apartment"  # built-in scene name or a mesh file path
    object: str = "crate"  # built-in object name or a mesh file path
    scene_mesh: MeshOptions = MeshOptions()  # how a scene file stands (up axis, scale)
    object_mesh: MeshOptions = MeshOptions()  # how an object file stands (up axis, scale, front)
    ground_truth: str = "outer"  # the surface the metrics score against: outer or visible (pz/sim/objects.py)
    motion: MotionConfig = MotionConfig()
    agent: AgentConfig = AgentConfig()
    camera: CameraConfig = CameraConfig()
    lighting: LightingConfig = LightingConfig()
    depth_noise: DepthNoiseConfig = DepthNoiseConfig()
    init: InitConfig = InitConfig()

    def __post_init__(self):
        check_ground_truth(self.ground_truth)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Observation:
    """What the agent senses and knows about itself at one step."""

    step: int
    rgb: np.ndarray  # [H, W, 3] uint8
    depth: np.ndarray  # [H, W] float32 z-depth in metres, 0 = invalid
    mask: np.ndarray  # [H, W] bool, the object's visible pixels
    T_world_cam: np.ndarray  # [4, 4] camera pose (known to the agent)
    K: np.ndarray  # [3, 3] intrinsics
    agent: AgentPose
    collided: bool  # the last forward step was refused


@dataclasses.dataclass(frozen=True, kw_only=True)
class Truth:
    """Ground truth at the current step; not for policies."""

    step: int
    T_world_obj: np.ndarray  # [4, 4]
    object_state: MotionState
    gt_points: np.ndarray  # [N, 3] in the object frame
    gt_colors: np.ndarray  # [N, 3]


class World:
    """A scene, a target and an agent; ``step`` advances all three by one time step."""

    def __init__(self, cfg: SimConfig = SimConfig(), scene: Scene | None = None, target: TargetObject | None = None):
        self.cfg = cfg
        self.scene = scene if scene is not None else load_scene(cfg.scene, cfg.scene_mesh)
        if target is None:
            target = load_object(cfg.object, options=cfg.object_mesh, ground_truth=cfg.ground_truth)
        self.target = target
        self.motion = ObjectMotion(cfg.motion)
        self.renderer = RaycastRenderer(self.scene.mesh, self.target.mesh, cfg.camera, cfg.lighting)
        self._footprint_radius = float(np.linalg.norm(self.target.footprint, axis=1).max())
        self._check_motion_step()
        self._seed = None

    def _check_motion_step(self) -> None:
        """The collision test looks only at where a step lands; a step no longer than the disc
        inside the footprint leaves no wall cell between two tested poses (docs/simulator.md#motions)."""
        m = self.cfg.motion
        step = max(m.speed_range[1], m.step_m) if m.kind == "cbb" else m.step_m
        f = self.target.footprint
        edges = np.roll(f, -1, 0) - f
        normals = np.stack([edges[:, 1], -edges[:, 0]], 1) / np.linalg.norm(edges, axis=1)[:, None]
        inscribed = max(float((f * normals).sum(1).min()), self.scene.occupancy.resolution)
        if step > inscribed:
            raise ConfigError(f"motion step {step:g} m is longer than the {inscribed:.3f} m the collision test "
                              f"can follow for object {self.target.name!r} (the radius of the disc inside its "
                              f"footprint): the object could pass through walls; use a shorter step_m / speed_range")

    # -- episode

    def reset(self, seed: int) -> Observation:
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ConfigError(f"World.reset: the seed must be a non-negative integer (the same seed gives the same "
                              f"episode), got {seed!r}")
        ss = np.random.SeedSequence(int(seed))
        init_ss, motion_ss, noise_ss = ss.spawn(3)
        self._seed = seed
        self._motion_rng = np.random.default_rng(motion_ss)
        self._noise_rng = np.random.default_rng(noise_ss)
        self.agent, (ox, oy, oyaw) = self._place(np.random.default_rng(init_ss))
        self.obj = self.motion.start(ox, oy, oyaw, self._motion_rng)
        self.t = 0
        return self._observe(collided=False)

    def step(self, action: Action) -> Observation:
        if self._seed is None:
            raise RuntimeError("call reset(seed) before step()")
        action = Action(action)
        proposed = apply_action(self.agent, action, self.cfg.agent)
        collided = False
        if action == Action.FORWARD:
            if self.agent_collides(proposed.x, proposed.y):
                collided = True
            else:
                self.agent = proposed
        else:
            self.agent = proposed
        self.move_object()
        self.t += 1
        return self._observe(collided)

    def move_object(self) -> None:
        """Advance the object alone by one step of its motion (``step`` does it after the agent's action)."""
        self.obj = self.motion.step(self.obj, self.object_free, self._motion_rng)

    def truth(self) -> Truth:
        return Truth(
            step=self.t,
            T_world_obj=self.T_world_obj,
            object_state=dataclasses.replace(self.obj),
            gt_points=self.target.gt_points,
            gt_colors=self.target.gt_colors,
        )

    @property
    def T_world_obj(self) -> np.ndarray:
        return planar_pose(self.obj.x, self.obj.y, self.obj.yaw)

    # -- collisions

    def footprint_world(self, x: float, y: float, yaw: float) -> np.ndarray:
        """The object's footprint polygon [K, 2] at a planar pose."""
        return self._footprint_rotated(yaw) + (x, y)

    def _footprint_rotated(self, yaw: float) -> np.ndarray:
        c, s = math.cos(yaw), math.sin(yaw)
        return self.target.footprint @ np.array([[c, s], [-s, c]])

    def object_free(self, x, y, yaw: float) -> bool:
        """The object at every (x, y) given (scalars or arrays) with ``yaw`` touches neither
        the scene nor the agent."""
        xy = np.stack(np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float)), -1).reshape(-1, 2)
        poly = self._footprint_rotated(yaw)
        r = self.cfg.agent.radius
        near = np.flatnonzero(np.hypot(*(xy - self.agent.xy).T) < r + self._footprint_radius)
        if len(near):
            rel = self.agent.xy[None] - xy[near]  # the agent in each translated polygon's frame
            if (point_polygon_distance(rel, poly) < r).any():
                return False
        return not self.scene.occupancy.polygons_collide(poly, xy).any()

    def agent_collides(self, x: float, y: float) -> bool:
        """The agent's disc at (x, y) would touch the scene or the object."""
        r = self.cfg.agent.radius
        if self.scene.occupancy.disc_collides((x, y), r):
            return True
        if math.hypot(self.obj.x - x, self.obj.y - y) >= r + self._footprint_radius:
            return False
        poly = self.footprint_world(*self.obj.pose())
        return point_polygon_distance(np.array([[x, y]]), poly)[0] < r

    # -- internals

    def _observe(self, collided: bool) -> Observation:
        T_wc = camera_pose(self.agent, self.cfg.camera)
        rgb, depth, mask = self.renderer.render(T_wc, self.T_world_obj)
        depth = add_depth_noise(depth, self.cfg.depth_noise, self._noise_rng)
        return Observation(
            step=self.t,
            rgb=rgb,
            depth=depth,
            mask=mask,
            T_world_cam=T_wc,
            K=self.cfg.camera.K,
            agent=self.agent,
            collided=collided,
        )

    def _place(self, rng: np.random.Generator):
        """Agent in a free pose with clearance; object ahead of it, in line of sight."""
        occ = self.scene.occupancy
        ic = self.cfg.init
        r = self.cfg.agent.radius
        ok = np.argwhere(occ.clearance() >= r + ic.agent_clearance + occ.half_diagonal)
        if not len(ok):
            raise ConfigError(f"scene {self.scene.name!r}: no free cell with {r + ic.agent_clearance:.2f} m clearance")
        for _ in range(ic.max_tries):
            iy, ix = ok[rng.integers(len(ok))]
            ax, ay = occ.centres(np.array(ix), np.array(iy)) + rng.uniform(-0.5, 0.5, 2) * occ.resolution
            ayaw = float(rng.uniform(-math.pi, math.pi))
            d = float(rng.uniform(*ic.distance_range))
            lat = float(rng.uniform(*ic.lateral_range))
            oyaw = float(rng.uniform(0.0, 2.0 * math.pi))
            c, s = math.cos(ayaw), math.sin(ayaw)
            ox, oy = ax + d * c - lat * s, ay + d * s + lat * c
            self.agent = AgentPose(x=float(ax), y=float(ay), yaw=ayaw)
            if occ.disc_collides((ax, ay), r) or not self.object_free(ox, oy, oyaw):
                continue
            if not self._line_of_sight(self.agent, ox, oy):
                continue
            return self.agent, (ox, oy, (oyaw + math.pi) % (2 * math.pi) - math.pi)
        raise ConfigError(f"scene {self.scene.name!r}: could not place agent and object in {ic.max_tries} tries")

    def _line_of_sight(self, agent: AgentPose, ox: float, oy: float) -> bool:
        """No scene geometry between the camera and the object's centre."""
        o = camera_pose(agent, self.cfg.camera)[:3, 3]
        h = float(self.target.size[2]) / 2
        d = np.array([ox, oy, h]) - o
        return bool(self.renderer.scene_hit(o[None], d[None])[0] > 1.0)
