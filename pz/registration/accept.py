"""The acceptance stage: whether an alignment may become a measurement and be merged into P.

An alignment is judged only on the frame points that P is expected to explain: P, z-buffered
into the frame at the candidate pose, covers them and does not lie behind them, like the pixels
whose rendered silhouette is nearly 1 in SplaTAM's tracking. A view that shows mostly new
surface is judged on its old part and merged whole. A result that turns the object faster than
a body turns since the last measurement is refused (the turn bound).
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from ..geometry import pose_error
from .config import RegistrationConfig
from .records import TRACK_STATES, Decision, Track
from .refine import Alignment, PlaneFit, plane_fit, plane_rmse, slid


@dataclasses.dataclass(frozen=True)
class Tests:
    """The tests a pose meets, in the order they are made (the first that fails is the refusal),
    and which bounds the fit's tests (overlap, fitness, rmse) read."""

    bounds: str  # "ordinary", "strict" or "" (no fit test)
    checks: tuple[str, ...]


# ICP's result: the fit's tests; degenerate: the weakest direction's information per point (a pose
# the prediction pins); slide: a pose that fits the frame better than one slid along any direction
# (accept.pinned: nothing else pins it); drag: a pass new surface dragged into place is refused
# (registrar._undragged); turn: the turn bound; suspect: a fit above the recheck's RMSE bound that the
# search cannot beat meets the strict bounds too
FIT = ("overlap", "fitness", "rmse", "degenerate", "drag", "turn")
UNPINNED = ("overlap", "fitness", "rmse", "slide", "drag", "turn")
# a lost track's hypotheses (Registrar.reacquire, pz.registration.reacquire)
VERIFY = ("unverifiable", "free_space", "rmse", "ambiguous")
SOURCES = ("guess", "moved", "coarse", "search", "hypotheses", "oracle")

# (where the pose came from, the track's state) -> its tests (docs/registration.md#acceptance). The
# prediction meets the ordinary bounds; a pose found without it (the coarse stage, the search, the
# reacquisition's moved guess) the strict ones, since a wrong one merged would leave a ghost in P. A
# pose the prediction cannot pin (it found none, or it coasted through a gap) must be pinned by the frame.
TESTS: dict[tuple[str, str], Tests] = {
    ("guess", "tracking"): Tests("ordinary", FIT),
    ("guess", "contradicted"): Tests("ordinary", (*FIT, "suspect")),
    ("guess", "lost"): Tests("ordinary", (*UNPINNED, "suspect")),
    ("moved", "lost"): Tests("strict", UNPINNED),
    **{(src, t): Tests("strict", UNPINNED) for src in ("coarse", "search") for t in TRACK_STATES},
    ("hypotheses", "lost"): Tests("", VERIFY),
    **{("oracle", t): Tests("", ()) for t in TRACK_STATES},
}


def tests_for(source: str, track: str) -> Tests:
    """The tests of a pose from ``source`` while the track is in state ``track`` (``TESTS``)."""
    try:
        return TESTS[source, track]
    except KeyError:
        raise ValueError(f"no pose comes from {source!r} while the track is {track!r}") from None


def row(source: str, track: Track | None) -> Tests:
    """``tests_for`` with the track's state read from ``track`` (None: a track being tracked)."""
    return tests_for(source, "tracking" if track is None else track.state)


def expected_overlap(points_cam: np.ndarray, T_obj_cam: np.ndarray, target_points: np.ndarray, cell_m: float,
                     margin: float) -> np.ndarray:
    """Which frame points [N, 3] (camera frame) P is expected to explain at pose ``T_obj_cam``: P's
    points [V, 3] (in O), projected into the camera and z-buffered on image cells ``cell_m`` wide
    at the frame's median depth, cover the point's cell, and the point lies no more than ``margin``
    in front of P's nearest surface there (nearer is surface P has not seen: an unseen side in
    front of a seen one; farther is a contradiction, and is judged). [N] bool.

    The z-buffer covers only the frame's own cells (P's points elsewhere cover no frame point), on a
    dense grid of them where that is small; ``tests/test_acceptance.py`` holds it to a per-point twin."""
    out = np.zeros(len(points_cam), bool)
    z = points_cam[:, 2]
    front = z > 0
    if not len(target_points) or not front.any() or not np.isfinite(cell_m) or np.median(z) <= 0:
        return out
    Ti = np.linalg.inv(T_obj_cam)
    q = target_points @ Ti[:3, :3].T + Ti[:3, 3]
    q = q[q[:, 2] > 1e-3]
    if not len(q):
        return out
    cell = cell_m / float(np.median(z))  # in the normalised image plane (x / z, y / z)
    cp, cq = overlap_cells(points_cam[front], cell), overlap_cells(q, cell)
    lo, hi = cp.min(0), cp.max(0)
    inside = (cq[:, 0] >= lo[0]) & (cq[:, 0] <= hi[0]) & (cq[:, 1] >= lo[1]) & (cq[:, 1] <= hi[1])
    cq, zq = cq[inside] - lo, q[inside, 2]
    cp = cp - lo
    width = int(hi[1] - lo[1] + 1)
    cells = int(hi[0] - lo[0] + 1) * width
    if cells <= _DENSE_CELLS:
        z_front = cell_minimum(cells, cq[:, 0] * width + cq[:, 1], zq)  # P's nearest depth in each cell
        zf = z_front[cp[:, 0] * width + cp[:, 1]]
    else:  # a frame spread over very many cells: only those it occupies
        keys, where = np.unique(cp[:, 0] * width + cp[:, 1], return_inverse=True)
        kq = cq[:, 0] * width + cq[:, 1]
        at = np.minimum(np.searchsorted(keys, kq), len(keys) - 1)
        hit = keys[at] == kq
        zf = cell_minimum(len(keys), at[hit], zq[hit])[where]
    out[front] = np.isfinite(zf) & (z[front] >= zf - margin)
    return out


_DENSE_CELLS = 1 << 22  # a dense z-buffer up to 4M cells (32 MB); beyond, the frame's occupied cells only


def cell_minimum(n: int, keys: np.ndarray, values: np.ndarray) -> np.ndarray:
    """[n] the least of ``values`` [K] in each cell ``keys`` [K] (ints in [0, n)), inf where none:
    ``np.minimum.at`` into an inf-filled array (tests/test_acceptance.py holds it to that), by
    sorting the keys once, about twice as fast for tens of thousands of points."""
    out = np.full(n, np.inf)
    if not len(keys):
        return out
    order = np.argsort(keys, kind="stable")
    k = keys[order]
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    out[k[starts]] = np.minimum.reduceat(values[order], starts)
    return out


def overlap_cells(x: np.ndarray, cell: float) -> np.ndarray:
    """The image cell [N, 2] of each point [N, 3] (camera frame, z > 0): the integer parts of
    x / z / cell and y / z / cell in the normalised image plane."""
    return np.floor(x[:, :2] / x[:, 2:3] / cell).astype(np.int64)


def judge(a: Alignment, cfg: RegistrationConfig, target_points: np.ndarray, spacing: float, source: str,
          track: Track | None = None, tree=None) -> tuple[Decision, PlaneFit | None]:
    """The decision on alignment ``a`` (a pose from ``source``; ``track``: the track's state,
    tracking without one) by the fit's tests and the turn bound of its row of ``TESTS``, and the
    fit of the points it judged (None when ICP failed); ``spacing``: the coarser of P's and the
    frame's point spacings, m; ``tree``: a ``cKDTree`` of ``a.target``'s points the slide test may
    reuse (built here if None). The row's drag and suspect checks compare several results: the
    registrar makes them."""
    tests = row(source, track)
    if not tests.bounds:
        raise ValueError(f"a pose from {source!r} is not judged by the fit's tests "
                         f"({', '.join(tests.checks) or 'none'})")
    strict = tests.bounds == "strict"
    if a.T is None:
        return Decision(ok=False, refusal="refine", detail=a.error, source=source, strict=strict), None
    if not np.isfinite(a.T).all():
        return Decision(ok=False, refusal="refine", detail="refinement diverged", source=source, strict=strict), None
    n = len(a.source.points)
    mask = expected_overlap(np.asarray(a.source.points), a.T, target_points, cfg.accept.overlap_cell * spacing,
                            a.distance)
    judged = int(mask.sum())
    corr = a.corr[mask[a.corr[:, 0]]] if len(a.corr) else a.corr
    fitness = len(corr) / judged if judged else 0.0
    # the RMSE of the judged points; the directions of all the correspondences: a box seen face-on
    # is one plane in the overlap, and a sliver of the next face pins the slide
    whole = plane_fit(a.source, a.target, a.T, a.corr)
    fit = dataclasses.replace(whole, rmse=plane_rmse(a.source, a.target, a.T, corr))
    # the slide test where the row makes it, and where a suspect fit may have to meet the strict bounds
    z = float("nan")
    if ("slide" in tests.checks or "suspect" in tests.checks) and whole.info is not None:
        z = pinned(a, whole, cfg.accept.slide, mask, tree)
    figures = {"source": source, "fitness": fitness, "rmse": fit.rmse, "overlap": judged / max(n, 1),
               "overlap_points": judged, "constraint": fit.weakest, "pinned": z}
    refusal, detail = _test(cfg, strict, "slide" in tests.checks, fitness, fit.rmse, fit.weakest, judged, n, z)
    if (not refusal and "turn" in tests.checks and track is not None and cfg.accept.turn_bound_deg > 0
            and track.T_obj_cam_still is not None):
        # the object's turn since then: T_obj_last^-1 T_obj = T_still T^-1, the angle between the two camera poses
        turned = pose_error(track.T_obj_cam_still, a.T)[0]
        bound = cfg.accept.turn_bound_deg * max(track.steps_since, 1)
        if turned > bound:
            refusal = "turn"
            detail = (f"turned {turned:.1f} deg in {track.steps_since} step(s) since the last measurement "
                      f"> {bound:.0f}")
    return Decision(ok=not refusal, refusal=refusal, detail=detail, strict=strict, **figures), fit


def strict_refusal(d: Decision, cfg: RegistrationConfig) -> tuple[str, str]:
    """(refusal, detail) of the strict test on an accepted decision's figures ("" when it passes)."""
    n = round(d.overlap_points / d.overlap) if d.overlap > 0 else 0
    return _test(cfg, True, True, d.fitness, d.rmse, d.constraint, d.overlap_points, n, d.pinned)


def pinned(a: Alignment, fit: PlaneFit, step: float, judged: np.ndarray | None = None, tree=None) -> float:
    """How surely the frame fits P better at ``a``'s pose than ``step`` m away along any of the
    fit's six directions, either way: McNemar's test on the frame's points, each an inlier (within
    half the step of P, or the last stage's distance if nearer) or not at both poses. Of the points
    whose status differs, ``lost`` are inliers only here and ``gained`` only there; were the two
    poses equally good each would be either with even odds, so z = (lost - gained) / sqrt(lost +
    gained) is about standard normal. The smallest z of the twelve (0 where no point changes: a
    plane slides freely along itself). A direction the surface's shape pins loses every point; one
    only P's or the view's edges pin loses the strip the edge sweeps. ``judged``: the points to
    count (all: None); ``tree``: a ``cKDTree`` of ``a.target``'s points (built if None)."""
    from scipy.spatial import cKDTree

    tree = cKDTree(np.asarray(a.target.points)) if tree is None else tree
    src = np.asarray(a.source.points)
    if judged is not None:  # the points P is expected to explain: new surface slid onto P proves nothing
        src = src[judged]
    reach = min(a.distance, step / 2)  # a point moved by the step can leave it

    def inliers(T: np.ndarray) -> np.ndarray:
        d, _ = tree.query(src @ T[:3, :3].T + T[:3, 3], distance_upper_bound=reach)
        return np.isfinite(d)

    here, directions = inliers(a.T), fit.directions
    z = float("inf")
    for k, s in itertools.product(range(6), (step, -step)):
        there = inliers(slid(fit, a.T, s, k, directions))
        lost, gained = int((here & ~there).sum()), int((there & ~here).sum())
        z = min(z, (lost - gained) / np.sqrt(lost + gained) if lost + gained else 0.0)
    return z


def _test(cfg: RegistrationConfig, strict: bool, slide: bool, fitness: float, rmse: float, weakest: float,
          judged: int, n: int, z: float = float("nan")):
    """(refusal, detail) of the fit's tests on the judged points, with the strict or the ordinary
    bounds ("" when they pass), and the slide test (statistic ``z``, ``pinned``) or the weakest
    direction's bound (``weakest``)."""
    b = cfg.accept.strict if strict else cfg.accept.ordinary
    min_points = cfg.accept.min_overlap_points
    if judged < min_points or judged < b.overlap * n:
        return "overlap", f"expected overlap {judged} of {n} points < {b.overlap:.0%} or {min_points}"
    if fitness < b.fitness:
        return "fitness", f"fitness {fitness:.2f} < {b.fitness}"
    if rmse > b.rmse:
        return "rmse", f"point-to-plane RMSE {1e3 * rmse:.1f} mm > {1e3 * b.rmse:.1f} mm"
    if slide:
        if not z >= cfg.accept.pinned_z:
            return "slides", (f"slides: {1e2 * cfg.accept.slide:g} cm along one direction fits as well "
                              f"(McNemar z {z:.1f} < {cfg.accept.pinned_z})")
    elif weakest < cfg.accept.constraint:  # a plane, or a sliver of one, fits anywhere along itself
        return "degenerate", f"degenerate: weakest direction {weakest:.4f} < {cfg.accept.constraint}"
    return "", ""
