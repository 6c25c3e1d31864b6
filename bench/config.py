"""The benchmark's root configuration: one dataclass composing every component's own config.

A run is fixed by a ``Config``: which episodes run (``design``), the user's meshes
(``objects``, ``scenes``) and the settings of each component, whose defaults live only in the
components' own dataclasses (the paper's values where it gives them). A preset (``bench.presets``) is a design
plus overrides of those defaults; a TOML file (``--config``) and ``--set key.path=value``
override further, key by key, and ``dumps`` writes the resolved configuration as a TOML file
that loads back to the same configuration (docs/configuration.md).

Files are read with the standard library's ``tomllib`` and written with ``tomli-w``; the
types come from the dataclasses themselves (``pz.config.from_mapping``), so there is no
second schema to keep in step.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import pathlib
import tomllib
from collections.abc import Mapping
from typing import Any

from graphs import EstimatorConfig
from pz.config import ConfigError, Count, NonNegativeInt, checked, coerce, from_mapping, merged, to_dict
from pz.episode import EpisodeConfig
from pz.mapper import MapperConfig
from pz.pipeline import PipelineConfig
from pz.planning import PlannerConfig
from pz.policies import NEEDS_MODEL, POLICIES, ActiveMapping, RandomWalk, RandomWalkConfig, TrackingConfig, TrackingOnly
from pz.sim import MOTIONS, OBJECTS, SCENES, MeshOptions, SimConfig

# every method of the paper, in its tables' order; name -> what the tables call it
METHODS = {"rw": "RW", "ris": "RIS", "to": "TO", "paparazzo": "Paparazzo"}
MOTION_ORDER = ("bb", "cbb", "fb", "sg")  # the paper's tables' order
# keys of SimConfig that each episode sets from the design (and the meshes' tables), not the file's [sim]
PER_EPISODE_SIM = ("scene", "object", "scene_mesh", "object_mesh")


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class Design:
    """Which episodes run: every (scene, object) pair (or only ``pairs``) x motion x run."""

    scenes: tuple = tuple(SCENES)  # built-in scene names or names of the [scenes] table
    objects: tuple = tuple(OBJECTS)  # built-in object names or names of the [objects] table
    motions: tuple = MOTIONS  # of bb, fb, sg, cbb
    runs: Count = 5  # runs per (scene, object, motion); run r uses seed + r for every method
    pairs: tuple = ()  # the (scene, object) pairs that run; empty: every scene with every object
    showcase: tuple = ()  # (scene, object, motion) whose reconstructions ``bench.tables --all`` draws; empty: none

    def __post_init__(self):
        for kind in ("scenes", "objects", "motions"):
            names = getattr(self, kind)
            if not names or len(set(names)) != len(names) or not all(isinstance(n, str) for n in names):
                raise ConfigError(f"design.{kind} must list distinct names, got {list(names)!r}")
        if bad := [m for m in self.motions if m not in MOTIONS]:
            raise ConfigError(f"design.motions: unknown motion {bad[0]!r}; valid: {', '.join(MOTIONS)}")
        for pair in self.pairs:
            if len(pair) != 2 or pair[0] not in self.scenes or pair[1] not in self.objects:
                raise ConfigError(f"design.pairs: {list(pair)!r} is not [scene, object] of design.scenes and "
                                  f"design.objects")
        if self.showcase and (len(self.showcase) != 3 or self.showcase[2] not in self.motions):
            raise ConfigError(f"design.showcase must be [scene, object, motion] of the design, got "
                              f"{list(self.showcase)!r}")

    def scene_objects(self) -> tuple:
        """The (scene, object) pairs whose episodes run, in the order of ``scenes``."""
        pairs = {tuple(p) for p in self.pairs}
        return tuple((s, o) for s in self.scenes for o in self.objects if not pairs or (s, o) in pairs)


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class MeshFile:
    """A user's mesh file and how it stands (``pz.sim.MeshOptions``)."""

    path: str  # OBJ, PLY, GLB or glTF; relative paths are read from the config file's folder
    up_axis: str = MeshOptions.up_axis  # z, y, or auto (y for glTF/GLB, z otherwise)
    scale: float = MeshOptions.scale  # metres per file unit
    front: str = MeshOptions.front  # objects: the axis that is the front, +x, -x, +y or -y

    def __post_init__(self):
        self.options()  # checks the values

    def options(self) -> MeshOptions:
        return MeshOptions(up_axis=self.up_axis, scale=self.scale, front=self.front)


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class Config:
    """Everything that defines a benchmark run; ``config_hash(method)`` digests what shapes one
    method's numbers (not the design, which only says which episodes run)."""

    name: str = "custom"  # the run's name: its default output folder, its captions
    seed: NonNegativeInt = 0  # run r of every (scene, object, motion) uses seed + r
    design: Design = Design()
    objects: dict[str, MeshFile] = dataclasses.field(default_factory=dict)  # user objects by name
    scenes: dict[str, MeshFile] = dataclasses.field(default_factory=dict)  # user scenes by name
    episode: EpisodeConfig = EpisodeConfig()  # step budget and scoring
    sim: SimConfig = SimConfig()  # camera, agent, motions' parameters, lighting, noise, placement
    mapper: MapperConfig = MapperConfig()  # perception, registration, P, keyframes, Gaussian model
    estimator: EstimatorConfig = EstimatorConfig()  # ekf or fixed_lag, and the mode gate
    planner: PlannerConfig = PlannerConfig()  # Mapping Mode (RIS, Paparazzo)
    tracking: TrackingConfig = TrackingConfig()  # Tracking Mode (TO, RIS, Paparazzo)
    random_walk: RandomWalkConfig = RandomWalkConfig()  # RW

    def __post_init__(self):
        for kind, builtin, user in (("scenes", SCENES, self.scenes), ("objects", OBJECTS, self.objects)):
            for n in user:
                if n in builtin:
                    raise ConfigError(f"{kind}.{n}: {n!r} is a built-in name; give the mesh another name")
            if bad := [n for n in getattr(self.design, kind) if n not in builtin and n not in user]:
                raise ConfigError(f"design.{kind}: unknown {kind[:-1]} {bad[0]!r}; valid: "
                                  f"{', '.join([*builtin, *user])} (a mesh of your own goes in [{kind}.NAME])")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise ConfigError(f"seed must be an integer, got {self.seed!r}")
    # -- what one episode runs with

    def scene_objects(self) -> tuple:
        return self.design.scene_objects()

    def sim_config(self, scene: str, obj: str, motion: str) -> SimConfig:
        s, o = self.scenes.get(scene), self.objects.get(obj)
        return dataclasses.replace(
            self.sim, scene=s.path if s else scene, object=o.path if o else obj,
            scene_mesh=s.options() if s else MeshOptions(), object_mesh=o.options() if o else MeshOptions(),
            motion=dataclasses.replace(self.sim.motion, kind=motion))

    def pipeline_config(self, method: str) -> PipelineConfig:
        """The mapper and estimator of ``method``'s episodes: the Gaussian model is on where the
        configuration keeps it for every method, or the method reads it."""
        mapper = dataclasses.replace(self.mapper, gaussian_model=self.mapper.gaussian_model or method in NEEDS_MODEL)
        return PipelineConfig(mapper=mapper, estimator=self.estimator)

    def policy_configs(self, method: str) -> dict:
        """The configs ``pz.policies.make_policy`` takes for ``method`` (only those it reads)."""
        cls = POLICIES.get(method)
        if cls is None:
            raise ConfigError(f"unknown method {method!r}; valid: {', '.join(POLICIES)}")
        out = {}
        if issubclass(cls, ActiveMapping):
            out["planner"] = self.planner
        if issubclass(cls, (ActiveMapping, TrackingOnly)):
            out["tracking"] = self.tracking
        if issubclass(cls, RandomWalk):
            out["random_walk"] = self.random_walk
        return out

    def method_doc(self, method: str) -> dict:
        """The settings that shape ``method``'s numbers, as plain data (what ``config_hash`` digests)."""
        sim = _shared_sim(self.sim)
        pipe = self.pipeline_config(method)
        mapper = to_dict(pipe.mapper)
        if self.oracle:  # what the oracle never reads stays out of its hash: its twins of several set-ups share rows
            mapper["registration"] = {"kind": "oracle"}
            for k in ORACLE_IGNORES:
                mapper.pop(k)
        doc = {"seed": self.seed, "episode": to_dict(self.episode), "sim": sim, "mapper": mapper,
               "estimator": to_dict(pipe.estimator),
               **{k: to_dict(v) for k, v in self.policy_configs(method).items()}}
        used = {k: {n: to_dict(v) for n, v in getattr(self, k).items() if n in getattr(self.design, k)}
                for k in ("objects", "scenes")}
        doc.update({k: v for k, v in used.items() if v})
        return doc

    @property
    def oracle(self) -> bool:
        """The oracle registration (every detected frame at its true pose): a diagnostic, not a method."""
        return self.mapper.registration.kind == "oracle"

    def label(self, method: str) -> str:
        """``method``'s name as tables, figures and reports print it: "RIS", or "RIS [oracle]"."""
        return METHODS[method] + (" [oracle]" if self.oracle else "")

    def config_hash(self, method: str) -> str:
        """A digest of everything that shapes ``method``'s episodes' numbers (but not of which run)."""
        return hashlib.sha256(json.dumps(self.method_doc(method), sort_keys=True).encode()).hexdigest()[:16]

    def describe(self) -> str:
        """The configuration in one line, as the tables' captions print it."""
        d, e, m, pl = self.design, self.episode, self.mapper, self.planner
        cam, mo = self.sim.camera, self.sim.motion
        n, every = len(d.scene_objects()), len(d.scenes) * len(d.objects)
        design = (f"{len(d.scenes)} scenes x {len(d.objects)} objects" if n == every
                  else f"{n} scene-object pairs ({len(d.scenes)} scenes, {len(d.objects)} objects)")
        curve = "every step" if e.curve_every == 1 else f"every {e.curve_every} steps (exact at the last)"
        stages = ", ".join(f"{100 * v:g} cm voxels at {100 * dd:g} cm" for v, dd in m.registration.refine.stages)
        return (f"{self.name}: {design} x {len(d.motions)} motions x {d.runs} run{'s' if d.runs > 1 else ''} x "
                f"{e.steps} steps at {cam.width}x{cam.height} px; Stop & Go phases of {mo.go_steps} / "
                f"{mo.stop_steps} steps; P in {100 * m.cloud_voxel:g} cm voxels; coverage within tau = "
                f"{100 * e.tau:g} cm of the object's {self.sim.ground_truth} surface, its curve scored {curve}; "
                f"Gaussian model {'on' if m.gaussian_model else 'only where a method reads it'} "
                f"({m.gaussians.iterations} iterations, {m.gaussians.max_keyframes} keyframes); "
                f"Mapping Mode over N_h = {pl.horizon} predicted poses (w_eig {pl.w_eig:g}, w_sync {pl.w_sync:g})"
                + (f", EIG reused for up to {pl.eig_max_age} steps" if pl.eig_max_age else "")
                + (", paths followed blind" if pl.execution == "blind" else
                   f", the object kept within {pl.keep_in_view_deg:g} deg of the view on the way")
                + (f"; once lost, 1 frame in {m.recover_every} registered" if m.recover_every > 1 else "")
                + f"; {_REGISTRATION[m.registration.kind]}"
                + ("" if self.oracle else f"; ICP stages {stages}")
                + f"; estimator {self.estimator.kind}, {_gate(self.estimator.gate)}")


def _gate(g) -> str:
    """The mode gate as captions name it, with the bounds that decide when Mapping Mode starts."""
    nis = f"NIS <= {g.tau_n:g}" if g.rule == "paper" else f"NIS within the chi-square(6) {g.level:g} quantile"
    return f"{g.rule} gate (U <= {g.tau_u:g}, {nis}, for {g.n_s} steps)"


# the mapper's settings the oracle registration never reads (its frames are placed, not registered)
ORACLE_IGNORES = ("guess_max_age", "target_growth", "reacquire", "recovery", "hypotheses", "verification",
                  "recover_every")

_REGISTRATION = {  # each registration kind as captions name it
    "guided": "this project's registration (guided by the prediction)",
    "paper": "the paper's registration (coarse stage on every frame, Colored ICP, every converged result merged)",
    "oracle": "ORACLE registration, a diagnostic: every detected frame placed at its true pose",
}


def _shared_sim(sim: SimConfig) -> dict:
    """``sim`` as plain data without what each episode sets from the design."""
    doc = to_dict(sim)
    for k in PER_EPISODE_SIM:
        doc.pop(k)
    doc["motion"].pop("kind")
    return doc


# -- files and overrides

def build(data: Mapping[str, Any], base: Config | None = None, where: pathlib.Path | None = None) -> Config:
    """``base`` (default: the paper's configuration) with the keys of ``data`` (a parsed TOML
    file or ``--set`` overrides) replaced; relative mesh paths are read from ``where``."""
    data = dict(data)
    base = Config() if base is None else base
    sim = data.get("sim")
    if isinstance(sim, Mapping):
        for k in PER_EPISODE_SIM:
            if k in sim:
                raise ConfigError(f"sim.{k} is set per episode: name scenes and objects in design.scenes and "
                                  f"design.objects, and a mesh file of your own in [scenes.NAME] / [objects.NAME]")
        if isinstance(sim.get("motion"), Mapping) and "kind" in sim["motion"]:
            raise ConfigError("sim.motion.kind is set per episode: list the motions in design.motions")
    meshes = {}
    for kind in ("objects", "scenes"):
        if kind not in data:
            continue
        got = dict(getattr(base, kind))
        for n, spec in coerce(data.pop(kind), dict[str, Any], kind).items():
            where_n = f"{kind}.{n}"
            if not isinstance(spec, Mapping):
                raise ConfigError(f"{where_n}: expected a table with path (and up_axis, scale, front), got {spec!r}")
            spec = dict(spec)
            if isinstance(spec.get("path"), str) and where is not None:
                spec["path"] = str((where / spec["path"]).resolve())  # an absolute path stays as it is
            got[n] = merged(got[n], spec, where_n) if n in got else from_mapping(MeshFile, spec, where_n)
        meshes[kind] = got
    return merged(dataclasses.replace(base, **meshes) if meshes else base, data)


def load(path: str | pathlib.Path, base: Config | None = None) -> Config:
    """A TOML configuration file applied over ``base``; a missing or malformed file, an unknown
    key or a bad value is a ConfigError naming it."""
    path = pathlib.Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"config file not found: {path}") from None
    except (OSError, UnicodeDecodeError) as err:
        raise ConfigError(f"config file {path} cannot be read: {err}") from None
    except tomllib.TOMLDecodeError as err:
        raise ConfigError(f"config file {path} is not valid TOML: {err}") from None
    return build(data, base, path.parent)


def parse_set(item: str) -> dict:
    """``key.path=value`` as a nested mapping; the value is read as a TOML value (``3``, ``0.5``,
    ``true``, ``[1, 2]``, ``"text"``), or taken as a plain string where it is not one."""
    key, sep, value = item.partition("=")
    parts = [k.strip() for k in key.split(".")]
    if not sep or not all(parts):
        raise ConfigError(f"--set wants KEY.PATH=VALUE, got {item!r}")
    try:
        parsed = tomllib.loads(f"v = {value.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        parsed = value.strip()
    out: dict = {}
    node = out
    for k in parts[:-1]:
        node = node.setdefault(k, {})
    node[parts[-1]] = parsed
    return out


def dumps(cfg: Config) -> str:
    """The configuration as a TOML file that ``load`` reads back to ``cfg``."""
    import tomli_w

    doc = to_dict(cfg)
    doc["sim"] = _shared_sim(cfg.sim)
    for kind in ("objects", "scenes"):
        if not doc[kind]:
            doc.pop(kind)
    header = ("# Paparazzo benchmark configuration (python -m bench.tables --config FILE); every key is "
              "documented in docs/configuration.md\n")
    return header + tomli_w.dumps(doc)


def config_file(folder: pathlib.Path, config_hash: str) -> pathlib.Path:
    """Where a results folder keeps the configuration behind one config hash."""
    return pathlib.Path(folder) / f"config-{config_hash}.toml"


def config_file_matches(path: pathlib.Path, config_hash: str) -> bool:
    """Whether ``path`` (a ``config-HASH.toml``) is the configuration of ``config_hash``: its table,
    as sorted JSON, digests to that hash (a file edited, truncated or put in its place does not)."""
    try:
        doc = tomllib.loads(pathlib.Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False
    return hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16] == config_hash


def check_config_file(path: pathlib.Path, config_hash: str) -> None:
    """A ConfigError if ``path`` exists and is not the configuration of ``config_hash``."""
    if path.exists() and not config_file_matches(path, config_hash):
        raise ConfigError(f"{path} is not the configuration of hash {config_hash} (edited, truncated or replaced): "
                          f"move it away and the run writes it again")


def save_configs(cfg: Config, methods, folder: pathlib.Path) -> list[pathlib.Path]:
    """Beside ``folder``'s results: for each of ``methods``' config hashes, the settings it
    digests (``Config.method_doc``) as TOML, written once; ``--config`` loads such a file over a
    preset, which gives the design. Returns the files written now."""
    import tomli_w

    folder = pathlib.Path(folder)
    by_hash: dict[str, list] = {}
    for m in methods:
        by_hash.setdefault(cfg.config_hash(m), []).append(m)
    written = []
    for h, ms in by_hash.items():
        path = config_file(folder, h)
        if path.exists():
            check_config_file(path, h)
            continue
        head = (f"# The configuration behind config hash {h} (methods {', '.join(ms)}, first stored by "
                f"{cfg.name!r}): every setting that shapes their numbers. The hash is the first 16 hex digits of "
                f"the SHA-256 of this table as sorted JSON.\n")
        tmp = path.with_suffix(".toml.tmp")
        folder.mkdir(parents=True, exist_ok=True)
        tmp.write_text(head + tomli_w.dumps(cfg.method_doc(ms[0])))
        tmp.replace(path)
        written.append(path)
    return written
