"""The benchmark's protocol presets: which episodes run, and how each is set up.

- ``paper``: the paper's protocol, 6 scenes x 4 objects x 4 motions x 5 runs x 500 steps at
  512 x 512, the coverage curve scored at every step, the Gaussian model on (2 Adam
  iterations per registered frame: the ten most informative views are as stable as between
  two seeds at 10 iterations, and the update takes less than half the time; README, "Speed
  of a step").
- ``default``: every scene and motion, each scene with two of the four objects (``HALF``:
  12 of the 24 scene-object pairs, each object in three scenes and each two objects together
  in one), once each: 192 episodes of the four methods, so that ``python -m bench.tables
  --all`` runs in about 20 minutes on two cores. 100 steps at 192 x 192, P in 1 cm voxels
  (at this resolution a pixel spans 1.5-2.5 cm on the object, and the registration is 3-4
  times faster on the coarser P), the curve scored every 5th step (exact at the last). Stop &
  Go's phases shrink with the budget, 20 steps instead of 100 (as 100 of the paper's 500), or
  it would never stop. Paparazzo's model takes 2 Adam iterations per frame (as the paper
  preset's), and a plan reuses the EIG of a plan at most 5 steps older (the views are fixed
  in O; on the 24 CBB episodes both together cost 0.9 coverage points, within the episodes'
  spread, and cut its time by a third; README). Once the track is lost, the mapper tries only
  every third frame that sees the object, each with the whole recovery (no curve of the TO
  and Paparazzo samples moved; README). The registration runs two ICP stages instead of
  three: 2 cm voxels at 8 cm, then P itself (5 mm voxels of a 1 cm P) at 3 cm. At this
  resolution the two fine stages both ran at about 3 cm, since a stage's distance is at least
  1.5 times the frame's point spacing, on nearly the same clouds; over the 384 episodes of
  ``wide`` the coverage per method and motion moved by less than 3 points either way (each
  within two standard errors), the episodes took 0.95 of the time, and 16 episodes had
  registrations about the wrong axis against 25 with three stages (README). The reduction is
  printed in every table's caption.
- ``wide``: the default's episodes on all 24 scene-object pairs (384 episodes, twice the
  default's time): the same configuration, so an episode both presets run has the same
  numbers in each, and their paired differences are resolved 1.4 times finer.
- ``smoke``: two scenes, two objects, two motions, 20 steps at 128 x 128 (Stop & Go phases
  of 5 steps), for CI.

Run r of a (scene, object, motion) uses seed ``seed + r`` for every method, so all methods
meet the same episode. The Gaussian model G_O is kept only where a preset turns it on: the
baselines' actions and scores read the point cloud P alone, so it changes none of their
numbers, and on a CPU it is most of a step's time.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json

from graphs import ESTIMATORS, EstimatorConfig, GateConfig
from graphs.gates import RULES
from pz.config import ConfigError, to_dict
from pz.episode import EpisodeConfig
from pz.gsmodel import GaussianModelConfig
from pz.mapper import MapperConfig
from pz.perception import PerceptionConfig
from pz.registration import RegistrationConfig
from pz.sim import MOTIONS, OBJECTS, SCENES, CameraConfig, MotionConfig, SimConfig

# every method of the paper, in its tables' order; name -> what the tables call it
METHODS = {"rw": "RW", "ris": "RIS", "to": "TO", "paparazzo": "Paparazzo"}


@dataclasses.dataclass(frozen=True)
class Preset:
    """A named protocol."""

    name: str
    scenes: tuple
    objects: tuple
    motions: tuple
    runs: int
    steps: int
    size: int  # square image side, pixels
    curve_every: int  # score the reconstruction exactly every this many steps
    min_points: int  # masked pixels with depth needed for a detection
    cloud_voxel: float  # voxel of the point cloud P, metres
    gaussian_model: bool
    sg_phase_steps: int = 100  # Stop & Go: steps of each go and each stop phase
    gaussian_iterations: int = 10  # the Gaussian model's optimisation steps per frame, where it is on
    gaussian_keyframes: int = 20  # and the keyframes optimised with each frame
    horizon: int = 60  # N_h: predicted poses Mapping Mode plans over (Paparazzo, RIS)
    eig_max_age: int = 0  # Paparazzo: a plan reuses the EIG of a plan at most this many steps older
    recover_every: int = 1  # once the track is lost, the mapper registers every this many frames that see the object
    icp_stages: tuple | None = None  # the registration's ICP stages, (voxel, distance) m; None: RegistrationConfig's
    estimator: str = "ekf"  # the object's pose estimator: ekf (the paper's) or fixed_lag
    gate: str = "paper"  # the mode gate's rule: paper (tau_n = 0.5) or calibrated (chi-square(6) quantile)
    seed: int = 0
    pairs: tuple | None = None  # the (scene, object) pairs that run; None: every scene with every object
    showcase: tuple | None = None  # (scene, object, motion) whose reconstructions ``bench.tables --all`` draws (README)

    def scene_objects(self) -> tuple:
        """The (scene, object) pairs whose episodes run, in the order of ``scenes``."""
        if self.pairs is None:
            return tuple((s, o) for s in self.scenes for o in self.objects)
        return tuple((s, o) for s in self.scenes for o in self.objects if (s, o) in self.pairs)

    def sim_config(self, scene: str, obj: str, motion: str) -> SimConfig:
        motion_cfg = MotionConfig(kind=motion, go_steps=self.sg_phase_steps, stop_steps=self.sg_phase_steps)
        return SimConfig(scene=scene, object=obj, motion=motion_cfg,
                         camera=CameraConfig(width=self.size, height=self.size))

    def episode_config(self, method: str = "to") -> EpisodeConfig:
        """The episode's set-up for ``method``: the Gaussian model is on where the preset keeps it
        or the method reads it."""
        from pz.policies import NEEDS_MODEL

        gaussians = GaussianModelConfig(iterations=self.gaussian_iterations, max_keyframes=self.gaussian_keyframes)
        registration = RegistrationConfig() if self.icp_stages is None else RegistrationConfig(icp_stages=self.icp_stages)
        mapper = MapperConfig(perception=PerceptionConfig(min_points=self.min_points), cloud_voxel=self.cloud_voxel,
                              registration=registration,
                              gaussians=gaussians, gaussian_model=self.gaussian_model or method in NEEDS_MODEL,
                              recover_every=self.recover_every)
        estimator = EstimatorConfig(kind=self.estimator, gate=GateConfig(rule=self.gate))
        return EpisodeConfig(steps=self.steps, mapper=mapper, estimator=estimator, curve_every=self.curve_every)

    def planner_config(self):
        from pz.planning import PlannerConfig

        return PlannerConfig(horizon=self.horizon, eig_max_age=self.eig_max_age)

    def config_hash(self, method: str = "to") -> str:
        """A digest of everything that shapes ``method``'s episodes' numbers (but not of which
        episodes run)."""
        from pz.policies import POLICIES, ActiveMapping, TrackingConfig, TrackingOnly

        doc = {"episode": to_dict(self.episode_config(method)),
               "sim": to_dict(self.sim_config(self.scenes[0], self.objects[0], self.motions[0])),
               "seed": self.seed}
        if method in POLICIES and issubclass(POLICIES[method], ActiveMapping):
            doc["planner"] = to_dict(self.planner_config())
        if method in POLICIES and issubclass(POLICIES[method], (ActiveMapping, TrackingOnly)):
            doc["tracking"] = to_dict(TrackingConfig())
        for k in ("scene", "object"):
            doc["sim"].pop(k)
        doc["sim"]["motion"].pop("kind")
        return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]

    def describe(self) -> str:
        """The preset in one line, as the tables' captions print it."""
        curve = "every step" if self.curve_every == 1 else f"every {self.curve_every} steps (exact at the last)"
        n, every = len(self.scene_objects()), len(self.scenes) * len(self.objects)
        design = (f"{len(self.scenes)} scenes x {len(self.objects)} objects" if n == every
                  else f"{n} scene-object pairs ({len(self.scenes)} scenes, {len(self.objects)} objects)")
        return (f"preset {self.name}: {design} x "
                f"{len(self.motions)} motions x {self.runs} run{'s' if self.runs > 1 else ''} x {self.steps} steps "
                f"at {self.size}x{self.size} px; Stop & Go phases of {self.sg_phase_steps} steps; "
                f"P in {100 * self.cloud_voxel:g} cm voxels; coverage curve scored {curve}; "
                f"Gaussian model {'on' if self.gaussian_model else 'only where a method reads it'} "
                f"({self.gaussian_iterations} iterations, {self.gaussian_keyframes} keyframes); "
                f"Mapping Mode over N_h = {self.horizon} predicted poses"
                + (f", EIG reused for up to {self.eig_max_age} steps" if self.eig_max_age else "")
                + (f"; once lost, 1 frame in {self.recover_every} registered" if self.recover_every > 1 else "")
                + ("" if self.icp_stages is None else
                   "; ICP stages " + ", ".join(f"{100 * v:g} cm voxels at {100 * d:g} cm" for v, d in self.icp_stages))
                + f"; estimator {self.estimator}, {self.gate} gate")


_ALL = dict(scenes=tuple(SCENES), objects=tuple(OBJECTS), motions=MOTIONS)
# the default's half of the 24 scene-object pairs, balanced: each scene with two objects, each
# object in three scenes, and each two objects together in one scene
HALF = (("studio", "crate"), ("studio", "armchair"), ("loft", "robot"), ("loft", "jug"),
        ("apartment", "crate"), ("apartment", "robot"), ("corridor", "armchair"), ("corridor", "jug"),
        ("storage", "crate"), ("storage", "jug"), ("office", "armchair"), ("office", "robot"))
_DEFAULT = dict(runs=1, steps=100, size=192, curve_every=5, min_points=60, cloud_voxel=0.01, gaussian_model=False,
                sg_phase_steps=20, gaussian_iterations=2, gaussian_keyframes=5, eig_max_age=5, recover_every=3,
                icp_stages=((0.02, 0.08), (0.005, 0.03)), showcase=("studio", "crate", "sg"))
PRESETS = {
    "smoke": Preset("smoke", ("studio", "loft"), ("jug", "robot"), ("bb", "sg"), runs=1, steps=20, size=128,
                    curve_every=1, min_points=40, cloud_voxel=0.01, gaussian_model=False, sg_phase_steps=5,
                    gaussian_iterations=3, gaussian_keyframes=5),
    "default": Preset("default", **_ALL, **_DEFAULT, pairs=HALF),
    "wide": Preset("wide", **_ALL, **_DEFAULT),
    "paper": Preset("paper", **_ALL, runs=5, steps=500, size=512, curve_every=1, min_points=300,
                    cloud_voxel=0.005, gaussian_model=True, gaussian_iterations=2),
}
PAPER = PRESETS["paper"]


def pair_names(pairs) -> str:
    """(scene, object) pairs as an error message lists them: "studio/crate, studio/armchair"."""
    return ", ".join(f"{s}/{o}" for s, o in pairs)


def choose(kind: str, names, valid) -> tuple:
    """``names`` (a comma-separated string or a sequence) checked against ``valid``; an unknown
    one is a ConfigError that lists the valid names."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    bad = [n for n in names if n not in valid]
    if bad or not names:
        what = f"unknown {kind} {bad[0]!r}" if bad else f"no {kind} given"
        raise ConfigError(f"{what}; valid: {', '.join(valid)}")
    return tuple(dict.fromkeys(names))  # as given, without repeats


def preset(name: str, scenes=None, objects=None, motions=None, runs: int | None = None,
           steps: int | None = None, horizon: int | None = None, estimator: str | None = None,
           gate: str | None = None) -> Preset:
    """A named preset, optionally narrowed to some scenes, objects or motions, or fewer runs or
    steps, or with Mapping Mode's horizon N_h, the estimator or the gate changed.

    Another estimator or gate than the preset's is a protocol of its own: its rows are stored
    under the name ``NAME+ESTIMATOR+GATE`` (e.g. ``default+fixed_lag+calibrated``), so that one
    results file holds every pair beside the preset's own rows."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}")
    p = PRESETS[name]
    changes = {}
    for kind, given, valid in (("scene", scenes, tuple(SCENES)), ("object", objects, tuple(OBJECTS)),
                               ("motion", motions, MOTIONS)):
        if given is not None:
            changes[kind + "s"] = choose(kind, given, valid)
    if p.pairs is not None and ("scenes" in changes or "objects" in changes):
        # narrowed to the scenes and objects that still meet in one of the preset's pairs
        run = dataclasses.replace(p, **changes).scene_objects()
        if not run:
            raise ConfigError(f"preset {name!r} pairs none of the scenes {', '.join(changes.get('scenes', p.scenes))} "
                              f"with any of the objects {', '.join(changes.get('objects', p.objects))}; its pairs: "
                              + pair_names(p.pairs))
        changes["scenes"] = tuple(dict.fromkeys(s for s, _ in run))
        changes["objects"] = tuple(o for o in changes.get("objects", p.objects) if o in {b for _, b in run})
    if runs is not None:
        if runs < 1:
            raise ConfigError(f"runs must be at least 1, got {runs}")
        changes["runs"] = runs
    if steps is not None:
        changes["steps"] = steps
    if horizon is not None:
        if horizon < 1:
            raise ConfigError(f"horizon must be at least 1, got {horizon}")
        changes["horizon"] = horizon
    if estimator is not None:
        changes["estimator"] = choose("estimator", [estimator], tuple(ESTIMATORS))[0]
    if gate is not None:
        changes["gate"] = choose("gate", [gate], tuple(RULES))[0]
    pair = (changes.get("estimator", p.estimator), changes.get("gate", p.gate))
    if pair != (p.estimator, p.gate):
        changes["name"] = f"{p.name}+{pair[0]}+{pair[1]}"
    return dataclasses.replace(p, **changes)
