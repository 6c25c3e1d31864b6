"""What a registration hands back: the pose and the one decision behind it."""

from __future__ import annotations

import dataclasses

import numpy as np

# why a frame was refused, as reports count it; Decision.refusal is finer (see CATEGORY)
REFUSALS = ("overlap", "fit", "degenerate", "turn", "free_space", "ambiguous", "other")
CATEGORY = {"overlap": "overlap", "fitness": "fit", "rmse": "fit", "degenerate": "degenerate", "slides": "degenerate",
            "turn": "turn", "points": "other", "coarse": "other", "refine": "other",
            # a lost track's hypotheses (pz.registration.reacquire): too little of P testable counts as overlap
            "unverifiable": "overlap", "free_space": "free_space", "ambiguous": "ambiguous"}


@dataclasses.dataclass(kw_only=True)
class RegistrationTimes:
    """Milliseconds spent per stage in one call."""

    prepare_ms: float = 0.0  # down-sampling, normals, features
    coarse_ms: float = 0.0  # the coarse stage and the search
    fine_ms: float = 0.0

    @property
    def total_ms(self) -> float:
        return self.prepare_ms + self.coarse_ms + self.fine_ms


# the track's state, which the mapper owns and hands in: tracking; contradicted (a result was refused by
# the turn bound since the last measurement: the result or the prediction is wrong); lost (no measurement
# for more than mapper.guess_max_age steps: the frame goes through the recovery)
TRACK_STATES = ("tracking", "contradicted", "lost")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Track:
    """The track as the mapper hands it to the registration: its state, which with where a pose
    came from picks the pose's tests (``accept.TESTS``), and what the turn bound reads."""

    state: str = "tracking"  # one of TRACK_STATES
    T_obj_cam_still: np.ndarray | None = None  # [4, 4] the camera in O had the object kept its last measured pose
    steps_since: int = 1  # since that measurement

    def __post_init__(self):
        if self.state not in TRACK_STATES:
            raise ValueError(f"unknown track state {self.state!r}; valid: {', '.join(TRACK_STATES)}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class Decision:
    """The acceptance test's verdict on one alignment, and the figures it was reached on."""

    ok: bool
    refusal: str = ""  # "" when ok; else points, coarse, refine, overlap, fitness, rmse, degenerate or turn (the
    # registrar's), or unverifiable, free_space, rmse or ambiguous (a lost track's hypotheses)
    detail: str = ""  # the refusal in words
    source: str = "guess"  # where the alignment started: guess, moved (a lost track's moved guess), coarse (the
    # coarse stage), search, hypotheses, oracle, or "" (none)
    strict: bool = False  # judged by the strict bounds (accept.TESTS)
    fitness: float = 0.0  # share of the judged points within the last stage's distance of P
    rmse: float = 0.0  # RMS point-to-plane distance of the judged points' correspondences, m
    overlap: float = 0.0  # share of the frame's points judged (P's expected overlap)
    overlap_points: int = 0
    constraint: float = 0.0  # the judged alignment's weakest direction per point (near 0: it could slide)
    pinned: float = float("nan")  # McNemar's z that the pose fits better than itself slid along any direction
    # (accept.pinned; nan where its row does not test it)

    @property
    def category(self) -> str:
        """The refusal as reports count it (REFUSALS), "" when accepted."""
        return CATEGORY[self.refusal] if self.refusal else ""


@dataclasses.dataclass(kw_only=True)
class RegistrationResult:
    """The outcome of one registration. ``T_obj_cam`` is None on failure; the measurement's noise is the
    estimator's R (an ICP covariance from the residuals was far too confident: docs/registration.md)."""

    ok: bool
    T_obj_cam: np.ndarray | None  # [4, 4] the camera in O
    decision: Decision  # the accepted attempt's, or of the refused ones the one that came closest to passing
    coarse_inliers: int
    times: RegistrationTimes
    rechecked: bool = False  # the result fitted far worse than the recent frames, so the search looked for a better one
    attempts: tuple = ()  # every attempt's Decision in the order they were made (the guess, coarse, search)

    @property
    def fitness(self) -> float:
        return self.decision.fitness

    @property
    def rmse(self) -> float:
        return self.decision.rmse

    @property
    def constraint(self) -> float:
        return self.decision.constraint

    @property
    def used_coarse(self) -> bool:
        """The pose came from the coarse stage or the search, not from the guess."""
        return self.decision.source in ("coarse", "search")

    @property
    def reason(self) -> str:
        """Why it failed ("" when ok)."""
        return self.decision.detail
