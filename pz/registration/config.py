"""The registration's configuration, one group per stage: the coarse stage, the refinement, the
search, and the acceptance test's bounds (``mapper.registration.coarse.method``, ...)."""

from __future__ import annotations

import dataclasses
import math

from ..config import ConfigError

KINDS = ("guided", "paper", "oracle")
COARSE = ("kiss_matcher", "fpfh")
COARSE_WHEN = ("always", "fallback")
FINE = ("colored_icp", "point_to_plane", "point_to_plane+colored_icp")


@dataclasses.dataclass(frozen=True, kw_only=True)
class CoarseConfig:
    """Global registration, with no guess."""

    method: str = "kiss_matcher"  # kiss_matcher or fpfh (Open3D's FPFH features with RANSAC)
    when: str = "fallback"  # always (every step, the paper) or fallback (no prediction, or refining it failed)
    voxel: float = 0.01  # voxel of the clouds given to the coarse stage, m
    fpfh_radius: float = 0.05  # FPFH feature radius, m
    kiss_normal_r_gain: float = 2.0  # KISS-Matcher's normal radius in voxels
    kiss_fpfh_r_gain: float = 5.0  # and its feature radius
    min_inliers: int = 12  # KISS-Matcher's final inliers (or RANSAC's correspondences) to trust it
    max_jump_deg: float = 30.0  # a result farther than this from the guess is discarded
    max_jump_m: float = 0.25

    def __post_init__(self):
        for field, valid in (("method", COARSE), ("when", COARSE_WHEN)):
            if getattr(self, field) not in valid:
                raise ConfigError(f"unknown registration.coarse.{field} {getattr(self, field)!r}; valid: {list(valid)}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RefineConfig:
    """Coarse-to-fine ICP from one start."""

    method: str = "point_to_plane+colored_icp"  # point_to_plane, colored_icp (the paper's) or both
    # (docs/registration.md)
    stages: tuple = ((0.02, 0.08), (0.01, 0.03), (0.005, 0.012))  # (voxel, max correspondence distance) m
    iterations: int = 30  # per stage
    tukey_gain: float = 0.5  # point-to-plane ICP's Tukey kernel width, as a share of its stage's distance
    spacing_gain: float = 1.5  # each stage's distance is at least this times the frame's point spacing
    normal_radius_gain: float = 10.0  # the target's normals: from at most normal_knn points within this many voxels
    normal_knn: int = 20
    colored_lambda: float = 0.999  # Colored ICP's weight of the geometric term against the colour term (Open3D: 0.968)
    colored_stages: int = 3  # with Colored ICP: the last this many stages are Colored, the others point-to-plane
    colored_below: float = 0.01  # both: Colored ICP where point-to-plane leaves the weakest direction below this
    colored_crop: bool = True  # Colored ICP sees only P's points within 3 stage distances of the frame (faster;
    # False: the whole of P, the slow twin tests hold it to)

    def __post_init__(self):
        if self.method not in FINE:
            raise ConfigError(f"unknown registration.refine.method {self.method!r}; valid: {list(FINE)}")
        if not self.stages or any(len(s) != 2 or not 0 < s[0] <= s[1] for s in self.stages):
            raise ConfigError(f"registration.refine.stages must be (voxel, distance) pairs with 0 < voxel <= distance, "
                              f"got {self.stages}")
        if not 0 < self.colored_lambda <= 1 or self.colored_stages < 0 or self.colored_below < 0:
            raise ConfigError(f"registration.refine.colored_lambda must lie in (0, 1], colored_stages and "
                              f"colored_below be >= 0, got {self.colored_lambda}, {self.colored_stages}, "
                              f"{self.colored_below}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class SearchConfig:
    """When the guess and the coarse stage both fail (or a result is suspect): poses near the guess."""

    enabled: bool = True
    yaw_deg: tuple = (-30.0, 30.0, 10.0)  # yaw about O's vertical: from, to, step
    step: float = 0.03  # translation grid step, m; the grid spans P's extent around the centroid offset
    points: int = 300  # frame points scored per pose
    tries: int = 3  # best distinct poses refined

    def __post_init__(self):
        y0, y1, dy = self.yaw_deg
        if not (self.step > 0 and dy > 0 and y0 <= y1 and self.tries >= 1 and self.points >= 1):
            raise ConfigError("registration.search: the step, the yaw step, tries and points must be positive "
                              f"and the yaw range ordered, got step {self.step}, yaw {self.yaw_deg}, "
                              f"tries {self.tries}, points {self.points}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Bounds:
    """The bounds of the fit's tests, on the part of the frame P is expected to explain."""

    overlap: float  # share of the frame's points that P's projection covers, at least
    fitness: float  # share of the overlap's points within the last stage's distance of P, at least
    rmse: float  # RMS point-to-plane distance of the judged points' correspondences, m, at most

    def check(self, where: str) -> None:
        if not (0 <= self.overlap <= 1 and 0 < self.fitness <= 1 and self.rmse >= 0):
            raise ConfigError(f"registration.accept.{where}: overlap must lie in [0, 1], fitness in (0, 1] and rmse "
                              f"be >= 0, got {self}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class AcceptConfig:
    """The acceptance test (docs/registration.md#acceptance): which bounds a pose meets is
    ``pz.registration.accept.TESTS``'s choice, by where it came from and the track's state."""

    ordinary: Bounds = Bounds(overlap=0.2, fitness=0.8, rmse=0.005)  # a pose from the prediction
    # a pose found without it (coarse stage, search, moved guess): a wrong one merged would leave a ghost in P for good
    strict: Bounds = Bounds(overlap=0.4, fitness=0.9, rmse=0.002)
    constraint: float = 0.002  # degenerate: a pose the prediction pins needs this much information per point in
    # its weakest direction (of all the frame's correspondences; rotations in units of their radius)
    slide: float = 0.02  # slides: a pose nothing but the frame pins must fit it better than the pose this far
    # along any of its directions, either way (accept.pinned; the benchmark calls a pose 2 cm off wrong)
    pinned_z: float = 2.33  # by McNemar's z at least this (2.33: one-sided, 1 %)
    min_overlap_points: int = 50  # and the expected overlap holds this many points, whichever bounds
    overlap_cell: float = 2.0  # P's projection is z-buffered on cells of this many point spacings
    turn_bound_deg: float = 15.0  # a result that turns the object by more than this many degrees a step since
    # the last measurement is refused (turn): a body turns a bounded amount a step however its path bends (the
    # benchmark's at most MotionConfig.turn_deg = 10; the rest is room for two measurements' errors); 0 = off
    drag_margin: float = 0.01  # a pass is dragged when a degenerate run from its start matches more than this share
    # more of the overlap's points at a lower RMSE (a sliver of a new face raises the RMSE but unmatches nothing)
    recheck_gain: float = 4.0  # a result with an RMSE above this many times the median of the last recheck_window
    recheck_floor: float = 0.001  #   accepted ones (and above recheck_floor, m) is suspect: the search looks for a
    recheck_window: int = 30  #   better-fitting pose near the guess, the best one is kept (docs/registration.md); 0 off

    def __post_init__(self):
        self.ordinary.check("ordinary")
        self.strict.check("strict")
        if self.recheck_gain < 0 or self.recheck_floor < 0 or self.recheck_window < 0:
            raise ConfigError(f"registration.accept.recheck_gain, recheck_floor and recheck_window must be >= 0, "
                              f"got {self.recheck_gain}, {self.recheck_floor}, {self.recheck_window}")
        if not (0 < self.slide < math.inf and math.isfinite(self.pinned_z) and self.constraint >= 0):
            raise ConfigError(f"registration.accept.slide must be positive and finite, pinned_z finite and "
                              f"constraint >= 0, got {self.slide}, {self.pinned_z}, {self.constraint}")
        if not 0 <= self.drag_margin <= 1:
            raise ConfigError(f"registration.accept.drag_margin must lie in [0, 1], got {self.drag_margin}")
        if not self.turn_bound_deg >= 0:
            raise ConfigError(f"registration.accept.turn_bound_deg must be >= 0 (0: off), got {self.turn_bound_deg}")
        if not self.overlap_cell > 0:
            raise ConfigError(f"registration.accept.overlap_cell must be positive, got {self.overlap_cell}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RegistrationConfig:
    """The registration: its variant, its stages and its acceptance test."""

    # guided: this project's (the prediction first, the coarse stage where it fails, the acceptance
    # test); paper: the paper's (the coarse stage on every frame, Colored ICP from its result, every
    # converged result merged); oracle: a diagnostic, every detected frame placed at its true pose,
    # which the benchmark hands in (docs/registration.md#variants)
    kind: str = "guided"
    coarse: CoarseConfig = CoarseConfig()
    refine: RefineConfig = RefineConfig()
    search: SearchConfig = SearchConfig()
    accept: AcceptConfig = AcceptConfig()
    min_points: int = 100  # frame points needed after down-sampling
    threads: int = 1  # Open3D's threads while registering; 1 gives bit-identical results (its TBB sums are not)
    seed: int = 0  # RANSAC's random stream

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ConfigError(f"unknown registration.kind {self.kind!r}; valid: {list(KINDS)}")
