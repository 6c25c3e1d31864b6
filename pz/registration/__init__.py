"""Registration of a frame's object points against the object's point cloud P (frame O).

A package of stages, each chosen by configuration (``RegistrationConfig``):

- ``coarse``: a global registration with no guess (KISS-Matcher, the paper's choice, or
  Open3D's FPFH features with RANSAC), used when there is no prediction or refining it failed;
- ``refine``: coarse-to-fine ICP with Tukey's kernel (Open3D's Colored ICP, the paper's choice;
  point-to-plane; or, the default, point-to-plane with Colored ICP where the shape leaves a
  direction weakly pinned), from the estimator's prediction when there is one;
- ``accept``: the one decision on an alignment (``Decision``): judged on the part of the frame
  P is expected to explain; refused when it leaves a direction free or turns the object faster
  than a body turns; a pose not found from the guess passes a stricter test (a wrong one merged
  into P leaves a ghost copy of the object there);
- ``search``: poses near the guess for a track the prediction has run away from, and for a
  result that fits far worse than the recent frames did.

``Registrar`` runs them in turn (``kind = "guided"``), or the paper's two stages alone
(``kind = "paper"``); ``kind = "oracle"`` is the mapper's, not the registrar's (``pz.mapper``).
A refused frame gives no measurement, never a wrong one.
Open3D runs on one thread here, so that the same frames give the same bits; its objects stay
inside this package, and callers see NumPy arrays (docs/registration.md).
"""

from .clouds import Frame
from .config import (
    COARSE,
    COARSE_WHEN,
    FINE,
    KINDS,
    AcceptConfig,
    Bounds,
    CoarseConfig,
    RefineConfig,
    RegistrationConfig,
    SearchConfig,
)
from .records import REFUSALS, TRACK_STATES, Decision, RegistrationResult, RegistrationTimes, Track
from .registrar import Registrar

__all__ = ["COARSE", "COARSE_WHEN", "FINE", "KINDS", "REFUSALS", "TRACK_STATES", "AcceptConfig", "Bounds",
           "CoarseConfig", "Decision", "Frame", "RefineConfig", "SearchConfig",
           "Registrar", "RegistrationConfig", "RegistrationResult", "RegistrationTimes", "Track"]
