"""The detector's calibrated error model (pure; the data lives in
common/optical/error_model.json, written by `tracker bench optical`).

The file (JSON, documented in docs/optical.md "Error model"):

    version            1
    generated_by       the command and its settings; seeds, frame counts
    size_px_edges      bin edges of the target's apparent size (px, visible span)
    snr_edges          bin edges of the blob's peak contrast in noise sigmas
    sigma_px           [size bin][snr bin] RMS centroid error per axis (px)
                       of found detections against the truth centroid of
                       the visible silhouette (null where a bin had no data)
    n                  [size bin][snr bin] detections behind each figure
    recall             [size bin] fraction of frames with the target visible
                       (at most half hidden) that gave a detection
    blur_px_edges / sigma_px_blur / recall_blur
                       the same vs motion blur length (px), all sizes
    false_detection_rate  found detections not on the target, per frame
    distractor_lock_frames  frames locked on a distractor
    latency_s          mean capture-to-publish delay the bench measured
                       (the fusion's fast path delays detections by it)

`sigma_px(size_px, snr)` looks the table up (nearest filled bin, then a
floor of `min_sigma_px`); with no file it uses a conservative analytic
fallback, 0.1 px + 2.5 px / snr * sqrt(size / 4), so the service runs
before the first calibration.
"""

from __future__ import annotations

import bisect
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

DEFAULT_PATH = Path(__file__).with_name("error_model.json")


def fallback_sigma_px(size_px: float, snr: float) -> float:
    return 0.1 + 2.5 / max(snr, 1.0) * math.sqrt(max(size_px, 1.0) / 4.0)


@dataclass
class ErrorModel:
    size_px_edges: list = field(default_factory=list)
    snr_edges: list = field(default_factory=list)
    sigma_table: list = field(default_factory=list)
    min_sigma_px: float = 0.05
    inflate: float = 1.0
    source: str = "fallback"
    data: dict = field(default_factory=dict)

    @classmethod
    def load(cls, path: str | Path | None = None) -> "ErrorModel":
        """The model from a JSON file (default: the calibrated one next to this
        module); the analytic fallback if the default file is absent. A file
        given explicitly that is missing or malformed raises ValueError."""
        p = Path(path) if path else DEFAULT_PATH
        if not p.exists():
            if path:
                raise ValueError(f"error model {p}: no such file")
            return cls()
        try:
            d = json.loads(p.read_text())
            m = cls(size_px_edges=[float(x) for x in d["size_px_edges"]],
                    snr_edges=[float(x) for x in d["snr_edges"]],
                    sigma_table=d["sigma_px"], source=str(p), data=d,
                    inflate=float(d.get("inflate", 1.0)))
        except (ValueError, KeyError, TypeError) as e:
            raise ValueError(f"error model {p}: {type(e).__name__}: {e}") from None
        if len(m.sigma_table) != len(m.size_px_edges) - 1 or any(
                len(row) != len(m.snr_edges) - 1 for row in m.sigma_table):
            raise ValueError(f"error model {p}: sigma_px must be [size bins][snr bins]")
        return m

    def sigma_px(self, size_px: float, snr: float) -> float:
        """1-sigma centroid error per axis (px) for a blob of that size and contrast."""
        if not self.sigma_table:
            return fallback_sigma_px(size_px, snr)
        i = min(max(bisect.bisect_right(self.size_px_edges, size_px) - 1, 0), len(self.sigma_table) - 1)
        j = min(max(bisect.bisect_right(self.snr_edges, snr) - 1, 0), len(self.snr_edges) - 2)
        row = self.sigma_table[i]
        v = row[j]
        if v is None:   # nearest filled bin of this size, else of any size
            filled = [(abs(jj - j), x) for jj, x in enumerate(row) if x is not None]
            if not filled:
                filled = [(abs(ii - i), x) for ii, r in enumerate(self.sigma_table)
                          for x in r if x is not None]
            v = min(filled)[1] if filled else fallback_sigma_px(size_px, snr)
        return max(float(v) * self.inflate, self.min_sigma_px)
