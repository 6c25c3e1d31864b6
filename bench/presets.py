"""The benchmark's named presets: each a design plus overrides of the paper's configuration.

- ``paper``: the paper's protocol, 6 scenes x 4 objects x 4 motions x 5 runs x 500 steps at
  512 x 512, the coverage curve scored at every step, Mapping Mode's paths followed blind as
  in the paper (``planner.execution``), the paper's registration (``mapper.registration.kind``:
  the coarse stage on every frame, Colored ICP, every converged result merged; ``--set
  mapper.registration.kind=guided`` runs this project's), the Gaussian model built only for
  Paparazzo, the one method that reads it, with 2 Adam iterations per registered frame
  (docs/results/2026-12-17-speed-of-a-step.md: the ten most informative views are as stable as
  between two seeds at 10 iterations, in under half the time).
- ``default``: every scene and motion, each scene with two of the four objects (``HALF``: 12
  of the 24 scene-object pairs, each object in three scenes and each two objects together in
  one), once each: 192 episodes of the four methods, so that ``make tables`` runs in under 30
  minutes on two cores. 100 steps at 256 x 256 (a detection needs 75 masked pixels, the
  paper configuration's 300 at 512 x 512 scaled by the pixel count), P in 1 cm voxels, two ICP
  stages, the curve scored every 5th step (exact at the last), Stop & Go phases of 20 steps (as
  100 of the paper's 500), the Gaussian model only for Paparazzo (2 iterations, 5 keyframes), EIG reused
  for up to 5 steps, and once the track is lost only every third frame registered. What each
  of these costs or saves is measured in docs/results/.
- ``wide``: the default's episodes on all 24 scene-object pairs (384 episodes): the same
  configuration, so an episode both run has the same config hash and the same numbers.
- ``smoke``: two scenes, two objects, two motions, 20 steps at 128 x 128, for CI.

Every caption prints the configuration it came from (``Config.describe``), and
``python -m bench.tables --preset NAME --print-config`` prints a preset in full.
"""

from __future__ import annotations

import dataclasses
from typing import Any

from bench.config import METHODS, Config, build, load, parse_set
from pz.config import ConfigError
from pz.perception import PerceptionConfig
from pz.sim.agent import CameraConfig

# the default's half of the 24 scene-object pairs, balanced: each scene with two objects, each
# object in three scenes, and each two objects together in one scene
HALF = (("studio", "crate"), ("studio", "armchair"), ("loft", "robot"), ("loft", "jug"),
        ("apartment", "crate"), ("apartment", "robot"), ("corridor", "armchair"), ("corridor", "jug"),
        ("storage", "crate"), ("storage", "jug"), ("office", "armchair"), ("office", "robot"))

_SIZE = 256  # the default's images, pixels a side


def _min_points(size: int) -> int:
    """The paper configuration's detection threshold at ``size`` x ``size`` pixels: the same
    apparent size of the object, scaled by the pixel count."""
    cam = CameraConfig()
    return round(PerceptionConfig().min_points * size * size / (cam.width * cam.height))


_DEFAULT = {
    "design": {"runs": 1, "showcase": ("studio", "crate", "sg")},
    "episode": {"steps": 100, "curve_every": 5},
    "sim": {"camera": {"width": _SIZE, "height": _SIZE}, "motion": {"go_steps": 20, "stop_steps": 20}},
    "mapper": {"perception": {"min_points": _min_points(_SIZE)}, "cloud_voxel": 0.01, "gaussian_model": False,
               "recover_every": 3,
               "gaussians": {"iterations": 2, "max_keyframes": 5},
               "registration": {"refine": {"stages": ((0.02, 0.08), (0.005, 0.03))}}},
    "planner": {"eig_max_age": 5},
}


PRESETS: dict[str, dict] = {
    "smoke": {
        "design": {"scenes": ("studio", "loft"), "objects": ("jug", "robot"), "motions": ("bb", "sg"), "runs": 1},
        "episode": {"steps": 20},
        "sim": {"camera": {"width": 128, "height": 128}, "motion": {"go_steps": 5, "stop_steps": 5}},
        "mapper": {"perception": {"min_points": 40}, "cloud_voxel": 0.01, "gaussian_model": False,
                   "gaussians": {"iterations": 3, "max_keyframes": 5}},
    },
    "default": {**_DEFAULT, "design": {**_DEFAULT["design"], "pairs": HALF}},
    "wide": _DEFAULT,
    # the Gaussian model only where a method reads it (exact: tests/test_episode.py)
    # and the paper's registration (coarse stage on every frame, Colored ICP, every converged result merged)
    "paper": {"mapper": {"gaussian_model": False, "gaussians": {"iterations": 2}, "registration": {"kind": "paper"}},
              "planner": {"execution": "blind"}},
}


def preset_config(name: str) -> Config:
    """The named preset, resolved."""
    if name not in PRESETS:
        raise ConfigError(f"unknown preset {name!r}; valid: {', '.join(PRESETS)}")
    return build({"name": name, **PRESETS[name]})


PAPER = preset_config("paper")


def resolve(name: str = "default", file=None, sets=()) -> Config:
    """The configuration of a run: preset ``name``, then the TOML ``file`` over it (if given; a
    list of files: each over the ones before), then each ``--set KEY.PATH=VALUE`` of ``sets`` in
    turn."""
    cfg = preset_config(name)
    for f in [] if file is None else file if isinstance(file, list | tuple) else [file]:
        cfg = load(f, cfg)
    for item in sets:
        cfg = build(parse_set(item), cfg)
    return cfg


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


def narrow(cfg: Config, scenes=None, objects=None, motions=None, runs: int | None = None) -> Config:
    """``cfg`` run on fewer scenes, objects or motions (each checked against the design), or
    with another number of runs. A design of pairs keeps only its pairs, and the scenes and
    objects still in one; narrowing to no pair is a ConfigError that lists them."""
    d = cfg.design
    changes: dict[str, Any] = {}
    for kind, given in (("scenes", scenes), ("objects", objects), ("motions", motions)):
        if given is not None:
            changes[kind] = choose(kind[:-1], given, getattr(d, kind))
    if runs is not None:
        if runs < 1:
            raise ConfigError(f"runs must be at least 1, got {runs}")
        changes["runs"] = runs
    if d.pairs and ("scenes" in changes or "objects" in changes):
        # the showcase is set again below, where the narrowed design still runs it
        kept = dataclasses.replace(d, pairs=(), showcase=(), **changes).scene_objects()
        run = [p for p in kept if p in {tuple(q) for q in d.pairs}]
        if not run:
            raise ConfigError(f"{cfg.name!r} pairs none of the scenes {', '.join(changes.get('scenes', d.scenes))} "
                              f"with any of the objects {', '.join(changes.get('objects', d.objects))}; its pairs: "
                              + pair_names(d.pairs))
        changes["scenes"] = tuple(dict.fromkeys(s for s, _ in run))
        changes["objects"] = tuple(o for o in changes.get("objects", d.objects) if o in {b for _, b in run})
        changes["pairs"] = tuple(run)
    if not changes:
        return cfg
    design = dataclasses.replace(d, **{**changes, "showcase": ()})
    s = d.showcase
    if s and s[0] in design.scenes and s[1] in design.objects and s[2] in design.motions:
        design = dataclasses.replace(design, showcase=s)
    return dataclasses.replace(cfg, design=design)


__all__ = ["HALF", "METHODS", "PAPER", "PRESETS", "choose", "narrow", "pair_names", "preset_config", "resolve"]
