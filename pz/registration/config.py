"""The registration's configuration: its stages and its acceptance test."""

from __future__ import annotations

import dataclasses

from ..config import ConfigError

KINDS = ("guided", "paper", "oracle")
COARSE = ("kiss_matcher", "fpfh")
COARSE_WHEN = ("always", "fallback")
FINE = ("colored_icp", "point_to_plane", "point_to_plane+colored_icp")


@dataclasses.dataclass(frozen=True, kw_only=True)
class RegistrationConfig:
    """Both stages of the registration and its success test."""

    # guided: this project's (the prediction first, the coarse stage where it fails, the acceptance
    # test and its guards); paper: the paper's (the coarse stage on every frame, Colored ICP from its
    # result, every converged result merged); oracle: a diagnostic, every detected frame placed at
    # its true pose, which the benchmark hands in (docs/registration.md#variants)
    kind: str = "guided"
    coarse: str = "kiss_matcher"  # global registration: kiss_matcher or fpfh
    coarse_when: str = "fallback"  # always (every step, the paper) or fallback (no prediction, or refining it failed)
    fine: str = "point_to_plane+colored_icp"  # point_to_plane, colored_icp (the paper's) or both (docs/registration.md)
    icp_stages: tuple = ((0.02, 0.08), (0.01, 0.03), (0.005, 0.012))  # (voxel, max correspondence distance) m
    icp_iterations: int = 30  # per stage
    coarse_voxel: float = 0.01  # voxel of the clouds given to the coarse stage, m
    fpfh_radius: float = 0.05  # FPFH feature radius, m
    kiss_normal_r_gain: float = 2.0  # KISS-Matcher's normal radius in voxels
    kiss_fpfh_r_gain: float = 5.0  # and its feature radius
    min_coarse_inliers: int = 12  # KISS-Matcher's final inliers (or RANSAC's correspondences) to trust it
    # the success test (docs/registration.md#acceptance), on the part of the frame P is expected to explain
    min_overlap: float = 0.2  # share of the frame's points that P's projection covers, at least
    min_overlap_points: int = 50  #   and this many of them
    overlap_cell: float = 2.0  # P's projection is z-buffered on cells of this many point spacings
    overlap_fitness: float = 0.8  # share of the overlap's points within the last stage's distance of P
    max_rmse: float = 0.005  # RMS point-to-plane distance of the judged points' correspondences, m
    min_constraint: float = 0.002  # the weakest direction per point of all the frame's correspondences, below
    # which it is refused
    strict_overlap: float = 0.4  # a pose found without the guess (coarse stage, search) must pass these stricter
    strict_overlap_fitness: float = 0.9  # tests: a wrong one merged into P would leave a ghost copy there for good
    strict_rmse: float = 0.002
    strict_constraint: float = 0.02
    turn_bound_deg: float = 15.0  # a result that turns the object by more than this many degrees a step since
    # the last measurement is refused (gate): a body turns a bounded amount a step however its path bends (the
    # benchmark's at most MotionConfig.turn_deg = 10; the rest is room for two measurements' errors); 0 = off
    # (docs/registration.md#acceptance)
    drag_margin: float = 0.01  # a pass is dragged when a degenerate run from its start matches more than this share
    # more of the overlap's points at a lower RMSE (a sliver of a new face raises the RMSE but unmatches nothing)
    recheck_gain: float = 4.0  # a result with an RMSE above this many times the median of the last recheck_window
    recheck_floor: float = 0.001  #   accepted ones (and above recheck_floor, m) is suspect: the search looks for a
    recheck_window: int = 30  #   better-fitting pose near the guess, the best one is kept (docs/registration.md); 0 off
    normal_radius_gain: float = 10.0  # the target's normals: from at most normal_knn points within this many voxels
    normal_knn: int = 20
    colored_lambda: float = 0.999  # Colored ICP's weight of the geometric term against the colour term (Open3D: 0.968)
    colored_stages: int = 3  # with Colored ICP: the last this many ICP stages are Colored, the others point-to-plane
    colored_below: float = 0.01
    colored_crop: bool = True  # Colored ICP sees only P's points within 3 stage distances of the frame (faster;
    # False: the whole of P, the slow twin tests hold it to)
    tukey_gain: float = 0.5  # point-to-plane ICP's Tukey kernel width, as a share of its stage's distance
    spacing_gain: float = 1.5  # each stage's distance is at least this times the frame's point spacing
    min_points: int = 100  # frame points needed after down-sampling
    max_jump_deg: float = 30.0  # a coarse result farther than this from the guess is discarded
    max_jump_m: float = 0.25
    search: bool = True  # when the guess and the coarse stage both fail: search poses near the guess
    search_yaw_deg: tuple = (-30.0, 30.0, 10.0)  # yaw about O's vertical: from, to, step
    search_step: float = 0.03  # translation grid step, m; the grid spans P's extent around the centroid offset
    search_points: int = 300  # frame points scored per pose
    search_tries: int = 3  # best distinct poses refined
    threads: int = 1  # Open3D's threads while registering; 1 gives bit-identical results (its TBB sums are not)
    seed: int = 0  # RANSAC's random stream

    def __post_init__(self):
        for field, valid in (("kind", KINDS), ("coarse", COARSE), ("coarse_when", COARSE_WHEN), ("fine", FINE)):
            if getattr(self, field) not in valid:
                raise ConfigError(f"unknown registration.{field} {getattr(self, field)!r}; valid: {list(valid)}")
        if not self.icp_stages or any(len(s) != 2 or not 0 < s[0] <= s[1] for s in self.icp_stages):
            raise ConfigError(f"registration.icp_stages must be (voxel, distance) pairs with 0 < voxel <= distance, "
                              f"got {self.icp_stages}")
        if not 0 < self.colored_lambda <= 1 or self.colored_stages < 0 or self.colored_below < 0:
            raise ConfigError(f"registration.colored_lambda must lie in (0, 1], colored_stages and colored_below "
                              f"be >= 0, got {self.colored_lambda}, {self.colored_stages}, {self.colored_below}")
        if self.recheck_gain < 0 or self.recheck_floor < 0 or self.recheck_window < 0:
            raise ConfigError(f"registration.recheck_gain, recheck_floor and recheck_window must be >= 0, "
                              f"got {self.recheck_gain}, {self.recheck_floor}, {self.recheck_window}")
        for field in ("overlap_fitness", "strict_overlap_fitness"):
            if not 0 < getattr(self, field) <= 1:
                raise ConfigError(f"registration.{field} must lie in (0, 1], got {getattr(self, field)}")
        for field in ("min_overlap", "strict_overlap"):
            if not 0 <= getattr(self, field) <= 1:
                raise ConfigError(f"registration.{field} must lie in [0, 1], got {getattr(self, field)}")
        if not 0 <= self.drag_margin <= 1:
            raise ConfigError(f"registration.drag_margin must lie in [0, 1], got {self.drag_margin}")
        if not self.turn_bound_deg >= 0:
            raise ConfigError(f"registration.turn_bound_deg must be >= 0 (0: off), got {self.turn_bound_deg}")
        if not self.overlap_cell > 0:
            raise ConfigError(f"registration.overlap_cell must be positive, got {self.overlap_cell}")
        y0, y1, dy = self.search_yaw_deg
        if not (self.search_step > 0 and dy > 0 and y0 <= y1 and self.search_tries >= 1 and self.search_points >= 1):
            raise ConfigError("registration.search_*: the step, the yaw step, tries and points must be positive "
                              f"and the yaw range ordered, got step {self.search_step}, yaw {self.search_yaw_deg}, "
                              f"tries {self.search_tries}, points {self.search_points}")
