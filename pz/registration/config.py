"""The registration's configuration, one group per stage: the coarse stage, the refinement, the
search, and the acceptance test's bounds (``mapper.registration.coarse.method``, ...)."""

from __future__ import annotations

import dataclasses
from typing import Annotated

from ..config import (
    ConfigError,
    Count,
    Degrees,
    Domain,
    NonNegative,
    NonNegativeInt,
    Positive,
    PositiveShare,
    Share,
    SignedDegrees,
    checked,
)

KINDS = ("guided", "paper", "oracle")
COARSE = ("kiss_matcher", "fpfh")
COARSE_WHEN = ("always", "fallback")
FINE = ("colored_icp", "point_to_plane", "point_to_plane+colored_icp")


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class CoarseConfig:
    """Global registration, with no guess."""

    method: str = "kiss_matcher"  # kiss_matcher or fpfh (Open3D's FPFH features with RANSAC)
    when: str = "fallback"  # always (every step, the paper) or fallback (no prediction, or refining it failed)
    voxel: Positive = 0.01  # voxel of the clouds given to the coarse stage, m
    fpfh_radius: Positive = 0.05  # FPFH feature radius, m
    kiss_normal_r_gain: Positive = 2.0  # KISS-Matcher's normal radius in voxels
    kiss_fpfh_r_gain: Positive = 5.0  # and its feature radius
    min_inliers: Annotated[int, Domain(3)] = 12  # KISS-Matcher's final inliers (RANSAC's correspondences) to trust
    max_jump_deg: Degrees = 30.0  # a result farther than this from the guess is discarded
    max_jump_m: Positive = 0.25  # or farther than this, m

    def __post_init__(self):
        for field, valid in (("method", COARSE), ("when", COARSE_WHEN)):
            if getattr(self, field) not in valid:
                raise ConfigError(f"unknown registration.coarse.{field} {getattr(self, field)!r}; valid: {list(valid)}")


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class RefineConfig:
    """Coarse-to-fine ICP from one start."""

    method: str = "point_to_plane+colored_icp"  # point_to_plane, colored_icp (the paper's) or both
    # (docs/registration.md)
    stages: tuple[tuple[Positive, Positive], ...] = ((0.02, 0.08), (0.01, 0.03), (0.005, 0.012))  # (voxel, max
    # correspondence distance) m
    iterations: Count = 30  # per stage
    tukey_gain: Positive = 0.5  # point-to-plane ICP's Tukey kernel width, as a share of its stage's distance
    spacing_gain: NonNegative = 1.5  # each stage's distance is at least this times the frame's point spacing
    normal_radius_gain: Positive = 10.0  # the target's normals: from at most normal_knn points within this many voxels
    normal_knn: Annotated[int, Domain(3)] = 20  # (the points of the normals' neighbourhood)
    colored_lambda: PositiveShare = 0.999  # Colored ICP's weight of the geometric term against the colour
    # term (Open3D's default: 0.968)
    colored_stages: NonNegativeInt = 3  # with Colored ICP: the last this many stages are Colored, the others
    # point-to-plane
    colored_below: NonNegative = 0.01  # both: Colored ICP where point-to-plane leaves the weakest direction below this
    colored_crop: bool = True  # Colored ICP sees only P's points within 3 stage distances of the frame (faster;
    # False: the whole of P, the slow twin tests hold it to)

    def __post_init__(self):
        if self.method not in FINE:
            raise ConfigError(f"unknown registration.refine.method {self.method!r}; valid: {list(FINE)}")
        if not self.stages or any(not s[0] <= s[1] for s in self.stages):
            raise ConfigError(f"registration.refine.stages must be (voxel, distance) pairs with voxel <= distance, "
                              f"got {self.stages}")


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class SearchConfig:
    """When the guess and the coarse stage both fail (or a result is suspect): poses near the guess."""

    enabled: bool = True  # false: no search, a failed guess is refused
    yaw_deg: tuple[SignedDegrees, SignedDegrees, Positive] = (-30.0, 30.0, 10.0)  # yaw about O's vertical:
    # from, to, step
    step: Positive = 0.03  # translation grid step, m; the grid spans P's extent around the centroid offset
    points: Count = 300  # frame points scored per pose
    tries: Count = 3  # best distinct poses refined

    def __post_init__(self):
        if not self.yaw_deg[0] <= self.yaw_deg[1]:
            raise ConfigError(f"registration.search.yaw_deg: the yaw range must be ordered, got {self.yaw_deg}")


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class Bounds:
    """The bounds of the fit's tests, on the part of the frame P is expected to explain."""

    overlap: Share  # share of the frame's points that P's projection covers, at least
    fitness: PositiveShare  # share of the overlap's points within the last stage's distance of P, at least
    rmse: NonNegative  # RMS point-to-plane distance of the judged points' correspondences, m, at most


@checked
@dataclasses.dataclass(frozen=True, kw_only=True)
class AcceptConfig:
    """The acceptance test (docs/registration.md#acceptance): which bounds a pose meets is
    ``pz.registration.accept.TESTS``'s choice, by where it came from and the track's state."""

    ordinary: Bounds = Bounds(overlap=0.2, fitness=0.8, rmse=0.005)  # a pose from the prediction
    # a pose found without it (coarse stage, search, moved guess): a wrong one merged would leave a ghost in P for good
    strict: Bounds = Bounds(overlap=0.4, fitness=0.9, rmse=0.002)
    constraint: NonNegative = 0.002  # degenerate: a pose the prediction pins needs this much information per point in
    # its weakest direction (of all the frame's correspondences; rotations in units of their radius)
    slide: Positive = 0.02  # slides: a pose nothing but the frame pins must fit it better than the pose this far
    # along any of its directions, either way (accept.pinned; the benchmark calls a pose 2 cm off wrong)
    pinned_z: float = 2.33  # by McNemar's z at least this (2.33: one-sided, 1 %)
    min_overlap_points: Annotated[int, Domain(6)] = 50  # and the expected overlap holds this many points,
    # whichever bounds
    overlap_cell: Positive = 2.0  # P's projection is z-buffered on cells of this many point spacings
    turn_bound_deg: Degrees = 15.0  # a result that turns the object by more than this many degrees a step since
    # the last measurement is refused (turn): a body turns a bounded amount a step however its path bends (the
    # benchmark's at most MotionConfig.turn_deg = 10; the rest is room for two measurements' errors); 0 = off
    drag_margin: Share = 0.01  # a pass is dragged when a degenerate run from its start matches more than this share
    # more of the overlap's points at a lower RMSE (a sliver of a new face raises the RMSE but unmatches nothing)
    recheck_gain: NonNegative = 4.0  # a result with an RMSE above this many times the median of the last
    # recheck_window accepted ones (and above recheck_floor) is suspect: the search looks for a better-fitting pose
    # near the guess, the best one is kept (docs/registration.md)
    recheck_floor: NonNegative = 0.001  # m: the suspect RMSE is at least this
    recheck_window: NonNegativeInt = 30  # accepted results the median is taken over; 0: no recheck


@checked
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
    min_points: Annotated[int, Domain(6)] = 100  # frame points needed after down-sampling
    threads: Count = 1  # Open3D's threads while registering; 1 gives bit-identical results (its TBB sums are not)
    seed: NonNegativeInt = 0  # RANSAC's random stream

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ConfigError(f"unknown registration.kind {self.kind!r}; valid: {list(KINDS)}")
