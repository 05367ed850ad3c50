"""Which known object is a cluster? Every library model is fitted to it
(``perception.registration``) and the best valid fit wins.

The score of a model is its fit's cost (the truncated RMS distance of the cluster's points
to the model's surface, m; lower is better). A model whose fit is not valid (too few
points on its surface, too large an error, not resting on the seabed) cannot win; when no
model is valid the answer is "unknown" with every model's reason. ``confidence`` is the
runner-up's cost over the winner's, minus one (0: a tie).

Not for: segmentation (``perception.segmentation``) or tracking (``perception.objects``).
"""

import dataclasses

import numpy as np

from perception.object_models import LIBRARY, object_model
from perception.registration import ModelMatcher, PoseEstimate, RegistrationConfig


@dataclasses.dataclass
class Recognition:
    """name: the winning model, or "unknown"; estimate: its pose estimate (None when
    unknown); confidence (>= 0); candidates: every model's estimate; reason: why unknown."""

    name: str
    estimate: PoseEstimate | None
    confidence: float
    candidates: dict
    reason: str


class Recognizer:
    """Holds a matcher per library model (features made once)."""

    def __init__(self, names=LIBRARY, cfg: RegistrationConfig | None = None):
        self.matchers = {n: ModelMatcher(object_model(n), cfg) for n in names}

    def recognize(self, cluster_W: np.ndarray, seabed=None) -> Recognition:
        """Name the cluster (n,3 points in W, m) resting on ``seabed`` (a, b, c, d)."""
        cands = {n: m.estimate(cluster_W, seabed=seabed) for n, m in self.matchers.items()}
        valid = sorted((e.cost_m, n) for n, e in cands.items() if e.valid)
        if not valid:
            reason = "; ".join(f"{n}: {e.reason}" for n, e in cands.items())
            return Recognition("unknown", None, 0.0, cands, f"no model fits ({reason})")
        best_cost, best = valid[0]
        others = sorted(e.cost_m for n, e in cands.items() if n != best)
        runner = others[0] if others else np.inf
        confidence = float(runner / max(best_cost, 1e-9) - 1.0)
        return Recognition(best, cands[best], confidence, cands, "")
