"""Whether odometry's heading is good enough to lead the local match.

Local SLAM has two heading measurements per scan: the odometry prediction (the previous pose
plus odometry's turn) and the correlative search against the submap. :class:`TrustTest` watches
their difference (the heading innovation) over the moving scans and says whether odometry is
trusted; then the local match's rotation priors pull to the prediction instead of the search's
heading. See docs/slam-notes.md for what this decides on the benchmark logs, and for
the noise models that were tried in its place.
"""

from __future__ import annotations

import math

__all__ = ["TrustTest"]


class TrustTest:
    """Odometry heading trusted or not, from the running statistics of its heading innovation.

    ``innovation`` is the search's heading (under the weak rotation cost, so the prediction
    does not pull it) minus the odometry prediction, for a scan that moved. Over about
    ``window`` moving scans the running RMS of the innovation (each term clipped at 2 deg, so a
    mismatch counts as one large error, not an unbounded one) and the share of it that is a
    steady bias (|mean| / RMS) decide, with 10% hysteresis, whether odometry is trusted: noisy
    odometry (RMS over ``rms_deg``) and biased odometry (bias share over ``bias_share``) are not.
    """

    def __init__(self, rms_deg: float, bias_share: float, window: float, min_samples: int) -> None:
        self.rms_deg = float(rms_deg)
        self.bias_share = float(bias_share)
        self.window = float(window)
        self.min_samples = int(min_samples)
        self.ms = 0.0
        self.mean = 0.0
        self.n = 0
        self.trusted = False
        self.trusted_from: int | None = None  # moving scans seen when trust last began

    def update(self, innovation: float) -> None:
        """One moving scan's heading innovation (rad)."""
        clip = math.radians(2.0)
        e = min(max(innovation, -clip), clip)
        self.n += 1
        a = max(1.0 / self.window, 1.0 / self.n)
        self.ms += a * (e * e - self.ms)
        self.mean += a * (e - self.mean)
        if self.n < self.min_samples:
            return
        rms = math.sqrt(self.ms)
        share = abs(self.mean) / max(rms, 1e-9)
        ratio = max(math.degrees(rms) / self.rms_deg, share / self.bias_share)
        if self.trusted and ratio > 1.1:
            self.trusted = False
        elif not self.trusted and ratio < 1.0 / 1.1:
            self.trusted = True
            self.trusted_from = self.n

    def summary(self) -> dict[str, float | bool]:
        """The running statistics (degrees) and the decision."""
        rms = math.sqrt(self.ms)
        return {
            "heading_innovation_rms_deg": round(math.degrees(rms), 4),
            "heading_innovation_bias_share": round(abs(self.mean) / max(rms, 1e-9), 4),
            "trusted": self.trusted,
        }
