"""Small-target detector (pure core, no I/O): find the aircraft in a grey frame.

The pipeline, per frame (docs/optical.md, "The detector"):

1. Frame checks (`frame_problem`): wrong size, blank, saturated, torn: the
   frame gives "no detection" with that reason and is counted.
2. Sky/background estimate at low resolution: the frame is averaged down by
   `f` (4, or 8 for large expected targets) and a morphological *closing*
   with a kernel wider than the largest expected target removes every dark
   object smaller than the kernel while keeping the sky's gradient, clouds
   and glare (a closing preserves a linear ramp exactly). Upsampled (linear)
   it is the background the target is seen against.
3. Local contrast: residual = background - frame (a dark-on-sky top-hat;
   the bright polarity, frame - opening, is optional). The noise level is
   the residual's robust spread (16/50/84 % points of its histogram,
   refreshed every few frames).
4. Blob extraction: the residual above `k_sigma` noise sigmas (and at least
   `min_contrast_dn` grey levels) in 8-connected components; each blob's
   sub-pixel centroid is the residual-weighted centroid of its support above
   a lower hysteresis level (`k_sigma_low`), i.e. of the visible silhouette
   weighted by its partial pixel coverage; its size is the support's larger
   bounding-box side.
5. Per blob, the measures the lock tracker decides with: area, fill,
   elongation, peak contrast (grey levels and in noise sigmas), whether it
   touches a saturated region (sun, glare) or the frame edge, and the
   background's spread around it (a notch in a cloud edge is a "blob" whose
   surroundings change by more than its own contrast) and its sharpness
   (the steepest step between neighbouring pixels over its peak: an
   aircraft's silhouette has hard edges at any size, a gap between clouds
   is a soft valley).

Masks: rectangles excluded from detection (the frame counter's pixels, an
on-screen display) are filled with the background before anything else.

Works on a region of interest too (`roi`): the tracker passes the gate
window around its prediction while locked, which keeps the cost per frame
well below a full-frame search.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.fft

from common.params import declared, param

POLARITIES = ("dark", "bright", "both")
_K5 = np.ones((5, 5), np.uint8)


@declared
@dataclass(frozen=True)
class DetectorParams:
    k_sigma: float = param(6.0, 3.0, 30.0, "sigma", "detection threshold in noise sigmas")
    k_sigma_low: float = param(2.0, 1.0, 10.0, "sigma", "centroid support threshold (hysteresis)")
    min_contrast_dn: float = param(6.0, 1.0, 100.0, "DN", "minimum blob contrast, grey levels")
    min_area_px: int = param(2, 1, 1000, "px", "smallest blob area", "int")
    max_size_px: float = param(320.0, 8, 2000, "px", "largest blob size (bounding box side)")
    search_size_px: float = param(48.0, 4, 400, "px",
        "largest target size a search without a size hint covers")
    max_candidates: int = param(12, 1, 64, "", "blobs kept per frame (by contrast)", "int")
    saturation_dn: int = param(250, 128, 255, "DN", "grey level counted as saturated", "int")
    noise_every: int = param(5, 1, 100, "frames", "noise estimate refresh period", "int")
    polarity: str = "dark"
    mask_rects: tuple = ()          # ((x0, y0, x1, y1), ...) pixel rectangles, end exclusive

    def __post_init__(self) -> None:
        if self.polarity not in POLARITIES:
            raise ValueError(f"polarity={self.polarity!r}: allowed {', '.join(POLARITIES)}")
        for r in self.mask_rects:
            if len(r) != 4 or not all(isinstance(v, int) and v >= 0 for v in r) \
                    or not (r[0] < r[2] and r[1] < r[3]):
                raise ValueError(f"mask_rects entry {r!r}: must be (x0, y0, x1, y1) integers, x0<x1, y0<y1")


@dataclass(slots=True)
class Blob:
    """One candidate: full-frame pixel coordinates (u right, v down; the
    centre of the top-left pixel is (0, 0))."""

    x_px: float
    y_px: float
    size_px: float            # larger bounding-box side of the support
    area_px: int              # pixels above the detection threshold
    support_px: int           # pixels above the hysteresis level
    peak_dn: float            # peak residual (grey levels)
    snr: float                # peak residual / noise sigma
    fill: float               # support / bounding-box area
    elongation: float         # major/minor axis ratio (>= 1)
    polarity: int             # +1 dark on the background, -1 bright
    near_saturation: bool     # touches a saturated region (sun, glare)
    at_edge: bool             # touches the frame (or ROI) edge: truncated
    bbox: tuple               # (x0, y0, x1, y1) end exclusive
    bg_range_dn: float = 0.0  # background's spread around the blob (a cloud edge: large)
    sharpness: float = 1.0    # steepest residual step between neighbours / peak (soft cloud gaps: low)
    seed_px: tuple = ()       # one pixel of its thresholded outline (window coordinates)


@dataclass(slots=True)
class FrameResult:
    blobs: list = field(default_factory=list)
    noise_dn: float = math.nan
    background_dn: float = math.nan
    problem: str = ""          # "" or why the frame cannot be used
    roi: tuple = ()            # the window searched (x0, y0, x1, y1)
    residual: dict = field(default_factory=dict)   # polarity -> (residual window uint8, its median)
    support_dn: float = 0.0    # the hysteresis level above the median (k_sigma_low sigmas)


def frame_problem(gray: np.ndarray, width_px: int, height_px: int, saturation_dn: int = 250) -> str:
    """'' if the frame is usable, else the reason: wrong_size, blank,
    saturated, torn (a truncated frame's bottom rows are one flat grey)."""
    if gray is None or gray.ndim != 2 or gray.dtype != np.uint8:
        return "wrong_size"
    h, w = gray.shape
    if w != width_px or h != height_px:
        return "wrong_size"
    sub = gray[::8, ::8]
    mean, std = cv2.meanStdDev(sub)
    mean, std = float(mean[0, 0]), float(std[0, 0])
    if np.count_nonzero(sub >= saturation_dn) > 0.6 * sub.size:
        return "saturated"
    if mean < 4.0 or std < 0.6:
        return "blank"
    # torn: the last rows identical and flat (a decoder fills a truncated
    # JPEG's missing rows with one value) while the frame above is not
    tail = gray[-max(8, h // 12):, ::4]
    if int(tail.max()) == int(tail.min()) and std > 1.0:
        top = gray[: h // 2: 4, ::4]
        if int(top.max()) != int(top.min()):
            return "torn"
    return ""


def _odd(n: float) -> int:
    k = int(math.ceil(n))
    return k if k % 2 else k + 1


def _hist_sigma(res: np.ndarray) -> tuple:
    """(median, sigma) of a uint8 residual from its histogram: sigma from the
    84 % and 50 % points (the lower half is clipped at 0)."""
    hist = cv2.calcHist([res], [0], None, [256], [0, 256]).ravel()
    c = np.cumsum(hist)
    n = c[-1]
    p50 = float(np.searchsorted(c, 0.50 * n))
    p84 = float(np.searchsorted(c, 0.8413 * n))
    return p50, max(p84 - p50, 0.7)


def _joined(res: FrameResult, thr_lo: dict, a: Blob, b: Blob, x0: int, y0: int) -> bool:
    """Are blobs a and b (same polarity) one object: their boxes overlap (b inside a's outline extent:
    a tail or wing tip of a small target the JPEG leaves a lighter pixel before), or they are
    8-connected through residual pixels above the hysteresis level (thr_lo: polarity -> level,
    k_sigma_low sigmas above the median) inside their joint box? Sky between them: two objects."""
    if a.polarity != b.polarity:
        return False
    if a.bbox[0] < b.bbox[2] and b.bbox[0] < a.bbox[2] and a.bbox[1] < b.bbox[3] and b.bbox[1] < a.bbox[3]:
        return True
    r = res.residual.get(a.polarity)
    if r is None or not a.seed_px or not b.seed_px:
        return False
    img = r[0]
    bx0 = max(min(a.bbox[0], b.bbox[0]) - x0 - 1, 0)
    by0 = max(min(a.bbox[1], b.bbox[1]) - y0 - 1, 0)
    bx1 = min(max(a.bbox[2], b.bbox[2]) - x0 + 1, img.shape[1])
    by1 = min(max(a.bbox[3], b.bbox[3]) - y0 + 1, img.shape[0])
    (ax, ay), (qx, qy) = a.seed_px, b.seed_px
    if not (bx0 <= ax < bx1 and by0 <= ay < by1 and bx0 <= qx < bx1 and by0 <= qy < by1):
        return False
    low = (img[by0:by1, bx0:bx1] > thr_lo[a.polarity]).astype(np.uint8)
    _, lab = cv2.connectedComponents(low, connectivity=8)
    la = lab[ay - by0, ax - bx0]
    return bool(la != 0 and la == lab[qy - by0, qx - bx0])


class Detector:
    """Stateful only for the noise estimate's refresh (per video source)."""

    def __init__(self, params: DetectorParams | None = None):
        self.params = params or DetectorParams()
        self._noise = {}            # polarity -> (median, sigma)
        self._n = 0

    def detect(self, gray: np.ndarray, roi: tuple | None = None,
               size_hint_px: float = math.nan, kernel_px: float = math.nan) -> FrameResult:
        """Candidates in a grey uint8 frame (already checked with
        frame_problem). roi: (x0, y0, x1, y1) window to search, None = all.
        size_hint_px: the expected target size (sets the background scale).
        kernel_px: a second look at the same frame with this closing width
        (px) instead (the lock's thin background, docs/optical.md): the
        noise is measured in that window and not kept, the refresh cadence
        is not advanced."""
        p = self.params
        second = kernel_px > 0
        h, w = gray.shape
        if roi is None:
            x0, y0, x1, y1 = 0, 0, w, h
        else:
            x0, y0 = max(0, int(roi[0])), max(0, int(roi[1]))
            x1, y1 = min(w, int(roi[2])), min(h, int(roi[3]))
        smax = p.search_size_px if not (size_hint_px > 0) else \
            min(max(1.6 * size_hint_px, 12.0), p.max_size_px)
        # the closing must not fit inside the silhouette: wider than its
        # thickness (wing chord, fuselage: well under half the span), and
        # for small targets wider than the whole blob
        kcore = min(1.6 * smax, 0.45 * smax + 24.0) if not second else float(kernel_px)
        f = (4 if kcore <= 88 else 8) if not second else (2 if kcore <= 44 else 4)
        kfull = kcore + 2 * f
        need = int(min(max(3.0 * kfull, 32), max(w, h)))
        if x1 - x0 < need:
            c = (x0 + x1) // 2
            x0, x1 = max(0, min(c - need // 2, w - need)), min(w, max(c - need // 2, 0) + need)
        if y1 - y0 < need:
            c = (y0 + y1) // 2
            y0, y1 = max(0, min(c - need // 2, h - need)), min(h, max(c - need // 2, 0) + need)
        x1 = x0 + max(f, (x1 - x0) // f * f)
        y1 = y0 + max(f, (y1 - y0) // f * f)
        win = gray[y0:y1, x0:x1]
        if p.mask_rects:
            win = win.copy()
            for (mx0, my0, mx1, my1) in p.mask_rects:
                ax0, ay0 = max(mx0 - x0, 0), max(my0 - y0, 0)
                ax1, ay1 = min(mx1 - x0, win.shape[1]), min(my1 - y0, win.shape[0])
                if ax0 < ax1 and ay0 < ay1:
                    # fill with the row just below/beside the mask (sky)
                    src_y = ay1 if ay1 < win.shape[0] else max(ay0 - 1, 0)
                    win[ay0:ay1, ax0:ax1] = win[src_y:src_y + 1, ax0:ax1]
        hh, ww = win.shape
        small = cv2.resize(win, (ww // f, hh // f), interpolation=cv2.INTER_AREA)
        k = max(3, _odd(kfull / f))
        kern = cv2.getStructuringElement(cv2.MORPH_RECT, (k, k))
        out = FrameResult(roi=(x0, y0, x1, y1))
        if not second:
            self._n += 1
        refresh = second or self._n % p.noise_every == 1 or p.noise_every == 1
        pols = ((1,) if p.polarity == "dark" else (-1,) if p.polarity == "bright" else (1, -1))
        blobs = []
        lows = {}
        # extend the small image by odd reflection (2 edge - mirror) so a sky
        # gradient stays a ramp across the border and the closing keeps it
        b = k // 2 + 1
        ext = cv2.addWeighted(cv2.copyMakeBorder(small, b, b, b, b, cv2.BORDER_REPLICATE), 2.0,
                              cv2.copyMakeBorder(small, b, b, b, b, cv2.BORDER_REFLECT_101), -1.0, 0.0)
        for pol in pols:
            op = cv2.MORPH_CLOSE if pol > 0 else cv2.MORPH_OPEN
            bg_small = cv2.morphologyEx(ext, op, kern)[b:-b, b:-b]
            bg = cv2.resize(bg_small, (ww, hh), interpolation=cv2.INTER_LINEAR)
            res = cv2.subtract(bg, win) if pol > 0 else cv2.subtract(win, bg)
            if second:
                med, sigma = _hist_sigma(res[::2, ::2])
            else:
                if refresh or pol not in self._noise:
                    self._noise[pol] = _hist_sigma(res[::2, ::2])
                med, sigma = self._noise[pol]
            out.noise_dn = sigma
            out.background_dn = float(bg_small.mean())
            out.residual[pol] = (res, med)
            out.support_dn = p.k_sigma_low * sigma
            thr = med + max(p.k_sigma * sigma, p.min_contrast_dn)
            thr_lo = med + p.k_sigma_low * sigma
            lows[pol] = thr_lo
            _, mask = cv2.threshold(res, thr, 255, cv2.THRESH_BINARY)
            # external contours: far cheaper than labelling on a sparse mask
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            if not contours:
                continue
            if len(contours) > 4 * p.max_candidates:
                contours = sorted(contours, key=len, reverse=True)[: 4 * p.max_candidates]
            for cnt in contours:
                bx, by, bw, bh = cv2.boundingRect(cnt)
                if max(bw, bh) > p.max_size_px:
                    continue
                a = cv2.countNonZero(mask[by:by + bh, bx:bx + bw])
                if a < p.min_area_px:
                    continue
                pad = 2
                ax0, ay0 = max(bx - pad, 0), max(by - pad, 0)
                ax1, ay1 = min(bx + bw + pad, ww), min(by + bh + pad, hh)
                r = res[ay0:ay1, ax0:ax1].astype(np.float32)
                own = np.zeros((ay1 - ay0, ax1 - ax0), np.uint8)
                cv2.drawContours(own, [cnt], -1, 1, thickness=cv2.FILLED, offset=(-ax0, -ay0))
                # support: above the low level and connected to this blob
                # (its dilated outline), so a neighbour does not pull it
                own = cv2.dilate(own, _K5)
                wgt = (r - med) * ((r > thr_lo) & (own > 0))
                mo = cv2.moments(wgt)
                s = mo["m00"]
                if s <= 0:
                    continue
                cx = ax0 + mo["m10"] / s
                cy = ay0 + mo["m01"] / s
                nsup = cv2.countNonZero(wgt)
                sbx, sby, sbw, sbh = cv2.boundingRect((wgt > 0).astype(np.uint8))
                sx0, sx1 = sbx, sbx + sbw - 1
                sy0, sy1 = sby, sby + sbh - 1
                size = float(max(sbw, sbh))
                mxx, myy, mxy = mo["mu20"] / s, mo["mu02"] / s, mo["mu11"] / s
                tr, det = mxx + myy, mxx * myy - mxy * mxy
                disc = math.sqrt(max(tr * tr / 4 - det, 0.0))
                l1, l2 = tr / 2 + disc, max(tr / 2 - disc, 1e-6)
                peak = float(r.max()) - med
                gx = np.abs(np.diff(r, axis=1)).max() if r.shape[1] > 1 else 0.0
                gy = np.abs(np.diff(r, axis=0)).max() if r.shape[0] > 1 else 0.0
                sharp = float(max(gx, gy)) / max(peak, 1e-6)
                bb = (x0 + ax0 + sx0, y0 + ay0 + sy0, x0 + ax0 + sx1 + 1, y0 + ay0 + sy1 + 1)
                near_sat = int(win[max(by - 3, 0):by + bh + 3, max(bx - 3, 0):bx + bw + 3].max()) >= p.saturation_dn
                at_edge = (ax0 + sx0 == 0 and x0 == 0) or (ay0 + sy0 == 0 and y0 == 0) or \
                    (ax0 + sx1 >= ww - 1 and x1 == w) or (ay0 + sy1 >= hh - 1 and y1 == h) or \
                    (ax0 + sx0 == 0 and x0 > 0) or (ay0 + sy0 == 0 and y0 > 0) or \
                    (ax0 + sx1 >= ww - 1 and x1 < w) or (ay0 + sy1 >= hh - 1 and y1 < h)
                # the background's spread around the blob (small image)
                sx_c, sy_c = cx / f, cy / f
                rr = max(2, int(math.ceil(0.5 * size / f)) + 1)
                bgn = bg_small[max(int(sy_c) - rr, 0):int(sy_c) + rr + 1,
                               max(int(sx_c) - rr, 0):int(sx_c) + rr + 1]
                bg_rng = float(int(bgn.max()) - int(bgn.min())) if bgn.size else 0.0
                blobs.append(Blob(
                    x_px=x0 + cx, y_px=y0 + cy, size_px=size, area_px=a, support_px=nsup,
                    peak_dn=peak, snr=peak / sigma, fill=nsup / float((sx1 - sx0 + 1) * (sy1 - sy0 + 1)),
                    elongation=math.sqrt(l1 / l2), polarity=pol, near_saturation=near_sat,
                    at_edge=bool(at_edge), bbox=bb, bg_range_dn=bg_rng, sharpness=sharp,
                    seed_px=(int(cnt[0, 0, 0]), int(cnt[0, 0, 1]))))
        # fragments of one object (a thin tail or wing tip split off by the
        # threshold) belong to the larger blob next to them, not a candidate
        # (joined to it at the support level: a separate object beside it,
        # a bird closing in, stays a blob of its own, or the lock would not
        # know something is there until it has merged into the target)
        blobs.sort(key=lambda b: -b.support_px)
        kept: list = []
        for b in blobs:
            for big in kept:
                gap = max(3.0, 0.25 * big.size_px)
                x0b, y0b, x1b, y1b = big.bbox
                inside = x0b <= b.x_px <= x1b and y0b <= b.y_px <= y1b and b.support_px <= big.support_px
                if inside or (x0b - gap <= b.x_px <= x1b + gap and y0b - gap <= b.y_px <= y1b + gap
                              and b.support_px < 0.25 * big.support_px
                              and _joined(out, lows, big, b, x0, y0)):
                    break
            else:
                kept.append(b)
        kept.sort(key=lambda b: -b.peak_dn * math.sqrt(b.support_px))
        out.blobs = kept[: p.max_candidates]
        return out


@dataclass(slots=True)
class Appearance:
    """The locked target's last clean look: its residual patch (grey levels
    above the residual's median, float32) and where its centroid lies in it."""

    patch: np.ndarray
    mask: np.ndarray           # float32 1 on the silhouette and a pixel around it, else 0
    cx_px: float               # centroid in patch pixels
    cy_px: float
    f_px: float                # focal length it was seen at
    size_px: float
    support_px: int
    snr: float
    dilated: np.ndarray | None = None   # the patch grey-dilated by a pixel (what it can darken, +-1 px)
    spectra: dict | None = None         # the robust match's template spectra (per FFT size) and grey levels

    def own(self) -> np.ndarray:
        if self.dilated is None:
            self.dilated = cv2.dilate(self.patch, np.ones((3, 3), np.uint8))
        return self.dilated

    def _cached(self, key, make):
        if self.spectra is None or len(self.spectra) >= 32:
            self.spectra = {}
        v = self.spectra.get(key)
        if v is None:
            v = self.spectra[key] = make()
        return v

    def template_spectra(self, n_rows: int, n_cols: int) -> np.ndarray:
        """The spectra (real FFT at n_rows x n_cols, conjugated) of mask,
        mask * patch and mask * patch^2: the templates of the robust match's
        three correlations (cached per FFT size)."""
        def make():
            m = self.mask.astype(np.float64)
            t = self.patch.astype(np.float64)
            return np.conj(scipy.fft.rfft2(np.stack((m, m * t, m * t * t)), s=(n_rows, n_cols)))
        return self._cached((n_rows, n_cols), make)

    def grey_levels(self) -> tuple:
        """The look's most common grey levels on its mask (its sky rim: 0,
        1, 2 ...): ((level, pixels), ...), at most 6, each at least 4 % of the mask."""
        def make():
            m = self.mask > 0
            vals, counts = np.unique(self.patch[m], return_counts=True)
            n_min = max(24, 0.04 * float(np.count_nonzero(m)))
            top = sorted(((float(v), int(c)) for v, c in zip(vals, counts) if c >= n_min), key=lambda vc: -vc[1])
            return tuple(top[:6])
        return self._cached("levels", make)

    def level_spectrum(self, n_rows: int, n_cols: int, level: float) -> np.ndarray:
        """The spectrum (as template_spectra) of mask * (patch == level)."""
        return self._cached((n_rows, n_cols, level), lambda: np.conj(scipy.fft.rfft2(
            self.mask.astype(np.float64) * (self.patch == level), s=(n_rows, n_cols))))


@functools.lru_cache(maxsize=64)
def _shifts(rr: int, radius_px: float) -> tuple:
    """Whole-pixel shifts within radius_px, nearest first."""
    return tuple(sorted(((dx, dy) for dy in range(-rr, rr + 1) for dx in range(-rr, rr + 1)
                         if dx * dx + dy * dy <= radius_px * radius_px + 1e-9),
                        key=lambda d: d[0] ** 2 + d[1] ** 2))


def appearance_of(res: FrameResult, blob: Blob, f_px: float, pad_px: int = 3) -> Appearance | None:
    thr_lo_dn = res.support_dn
    """The blob's patch from the frame's residual (None if out of the window)."""
    r = res.residual.get(blob.polarity)
    if r is None:
        return None
    img, med = r
    x0, y0 = res.roi[0], res.roi[1]
    bx0, by0, bx1, by1 = blob.bbox
    ax0, ay0 = bx0 - x0 - pad_px, by0 - y0 - pad_px
    ax1, ay1 = bx1 - x0 + pad_px, by1 - y0 + pad_px
    if ax0 < 0 or ay0 < 0 or ax1 > img.shape[1] or ay1 > img.shape[0]:
        return None
    patch = np.maximum(img[ay0:ay1, ax0:ax1].astype(np.float32) - med, 0.0)
    sil = (patch > thr_lo_dn).astype(np.uint8)
    if not sil.any():
        return None
    mask = cv2.dilate(sil, np.ones((3, 3), np.uint8)).astype(np.float32)
    return Appearance(patch, mask, blob.x_px - x0 - ax0, blob.y_px - y0 - ay0, f_px, blob.size_px,
                      blob.support_px, blob.snr)


def _parabola(a: float, b: float, c: float) -> float:
    """Sub-pixel offset of the minimum of three samples (b the smallest);
    NaN when the vertex is not inside the middle sample (a flat or pulled minimum)."""
    d = a - 2.0 * b + c
    if d <= 1e-9:
        return math.nan
    x = 0.5 * (a - c) / d
    return x if abs(x) < 0.5 else math.nan


def match_appearance(res: FrameResult, app: Appearance, polarity: int, u_px: float, v_px: float,
                     radius_px: float) -> tuple | None:
    """Find the target's last appearance in the frame's residual within
    radius_px of (u_px, v_px): the split of a blob the target merged into
    (a bird, a cloud edge). Sum of squared differences over the whole patch
    (the sky around the silhouette must be empty too, which a bird beside it
    is not, so the minimum sits on the target, not inside the bird); the
    minimum refined to sub-pixel by a parabola per axis.
    -> (u_px, v_px, mismatch, intrusion) with mismatch = SSD over the
    silhouette / its energy (0: identical, 1: nothing there) and intrusion =
    the energy off the silhouette inside the patch / the same (0: clear sky
    around it), or None."""
    r = res.residual.get(polarity)
    if r is None:
        return None
    img, med = r
    ph, pw = app.patch.shape
    x0, y0 = res.roi[0], res.roi[1]
    # the patch's top-left corner for a centroid at (u, v)
    tlx, tly = u_px - x0 - app.cx_px, v_px - y0 - app.cy_px
    rr = int(math.ceil(radius_px)) + 2      # the minimum's neighbours are in the search too
    sx0, sy0 = int(math.floor(tlx)) - rr, int(math.floor(tly)) - rr
    sx1, sy1 = int(math.ceil(tlx)) + rr + pw, int(math.ceil(tly)) + rr + ph
    if sx0 < 0 or sy0 < 0 or sx1 > img.shape[1] or sy1 > img.shape[0]:
        return None
    area = np.maximum(img[sy0:sy1, sx0:sx1].astype(np.float32) - med, 0.0)
    # over the silhouette (and a pixel around it) only: where a bird covers
    # the rest of the patch does not count against the target's position
    ssd = cv2.matchTemplate(area, app.patch, cv2.TM_SQDIFF, mask=app.mask)
    # the minimum over positions within the radius ...
    yy, xx = np.mgrid[0:ssd.shape[0], 0:ssd.shape[1]]
    far = (xx + sx0 - tlx) ** 2 + (yy + sy0 - tly) ** 2 > radius_px * radius_px
    _, _, loc, _ = cv2.minMaxLoc(np.where(far, np.float32(3.4e38), ssd))
    mx, my = loc
    best = float(ssd[my, mx])
    if far[my, mx] or not (0 < mx < ssd.shape[1] - 1 and 0 < my < ssd.shape[0] - 1):
        return None
    # ... must be a true minimum, not one pulled against the radius from
    # a better one outside it (the bird beside the target)
    nb = (float(ssd[my, mx - 1]), float(ssd[my, mx + 1]), float(ssd[my - 1, mx]), float(ssd[my + 1, mx]))
    if min(nb) < best:
        return None
    fx = _parabola(nb[0], best, nb[1])
    fy = _parabola(nb[2], best, nb[3])
    if not (math.isfinite(fx) and math.isfinite(fy)):
        return None
    energy = float((app.patch * app.patch * app.mask).sum())
    if energy <= 0:
        return None
    # something else inside the patch but off the silhouette: a bird touching
    # the target (its pixels may be on the silhouette too: the match is not clean)
    win = area[my:my + ph, mx:mx + pw]
    intrusion = float(((win * (1.0 - app.mask)) ** 2).sum()) / energy
    return (x0 + sx0 + mx + fx + app.cx_px, y0 + sy0 + my + fy + app.cy_px, best / energy, intrusion)


def match_appearance_robust(res: FrameResult, app: Appearance, polarity: int, u_px: float, v_px: float,
                            radius_px: float, extent_px: float = 0.0, foreign_sigma: float = 4.0) -> tuple | None:
    """The target's last appearance matched like `match_appearance`, but
    with the pixels of something else touching it left out: a bird or a
    second aircraft merged into the target's blob darkens the sky part of
    the target's patch (and may cover part of the silhouette). Those
    "foreign" pixels are found once, in frame coordinates, at the predicted
    placement: residual above `foreign_sigma` noise sigmas (and a fifth of
    the target's peak) outside the target's silhouette mask there, grown by
    a pixel. At each shift the SSD is taken over the mask minus the foreign
    pixels, divided by the template's energy over the same pixels.
    -> (u_px, v_px, mismatch, excluded, foreign) with excluded = the share
    of the silhouette's energy left out at the best shift and foreign = the
    foreign pixels in the searched window farther than extent_px (each
    axis) from the prediction (the target's own extent: a target coming out
    of a cloud darkens pixels its last, partly hidden, look did not have),
    or None (no true interior minimum within radius_px)."""
    r = res.residual.get(polarity)
    if r is None:
        return None
    img, med = r
    ph, pw = app.patch.shape
    x0, y0 = res.roi[0], res.roi[1]
    tlx, tly = u_px - x0 - app.cx_px, v_px - y0 - app.cy_px
    ix, iy = int(round(tlx)), int(round(tly))
    rr = int(math.ceil(radius_px + 0.5))    # the radius around the sub-pixel placement
    sx0, sy0 = ix - rr - 1, iy - rr - 1     # and the minimum's neighbours
    sx1, sy1 = ix + rr + 1 + pw, iy + rr + 1 + ph
    if sx0 < 0 or sy0 < 0 or sx1 > img.shape[1] or sy1 > img.shape[0]:
        return None
    area = np.maximum(img[sy0:sy1, sx0:sx1].astype(np.float32) - med, 0.0)
    sigma = res.noise_dn if res.noise_dn > 0 else 1.0
    thr = max(foreign_sigma * sigma, 0.2 * float(app.patch.max()))
    # what the target can darken at the predicted placement (its patch
    # grey-dilated by a pixel: the prediction's sub-pixel error): a pixel
    # darker than that by thr is something else's
    own = np.zeros(area.shape, np.float32)
    oy, ox = iy - sy0, ix - sx0
    own[oy:oy + ph, ox:ox + pw] = app.own()
    foreign = (area - own > thr).astype(np.uint8)
    if not foreign.any():
        # nothing darker than the target's look anywhere near: the plain
        # (OpenCV) match finds the same minimum, at a fraction of the cost
        m = match_appearance(res, app, polarity, u_px, v_px, radius_px)
        return None if m is None else (m[0], m[1], m[2], 0.0, 0)
    fy, fx = np.nonzero(foreign)
    n_foreign = int(np.count_nonzero((np.abs(fx + sx0 + x0 - u_px) > extent_px)
                                     | (np.abs(fy + sy0 + y0 - v_px) > extent_px)))
    t = app.patch
    e_all = float((t * t * app.mask).sum())
    if e_all <= 0:
        return None
    valid = 1.0 - cv2.dilate(foreign, np.ones((3, 3), np.uint8)).astype(np.float64)
    ch, cw = area.shape[0] - ph + 1, area.shape[1] - pw + 1
    if ph * pw * ch * cw <= _DIRECT_MAX:
        cost, en = _robust_cost_direct(area, valid, app, thr)
    else:
        cost, en = _robust_cost(area, valid, app, float(np.float32(thr)))
    cost = np.where(en > 0.25 * e_all, cost, 3.4e38)
    ch, cw = cost.shape
    yy, xx = np.mgrid[0:ch, 0:cw]
    far = (xx + sx0 - tlx) ** 2 + (yy + sy0 - tly) ** 2 > radius_px * radius_px
    c = np.where(far, 3.4e38, cost)
    my, mx = np.unravel_index(int(np.argmin(c)), c.shape)
    best = float(c[my, mx])
    if far[my, mx] or best >= 3e38 or not (0 < mx < cw - 1 and 0 < my < ch - 1):
        return None
    nb = (float(cost[my, mx - 1]), float(cost[my, mx + 1]), float(cost[my - 1, mx]), float(cost[my + 1, mx]))
    if min(nb) < best or max(nb) >= 3e38:
        return None
    fx = _parabola(nb[0], best, nb[1])
    fy = _parabola(nb[2], best, nb[3])
    if not (math.isfinite(fx) and math.isfinite(fy)):
        return None
    excluded = 1.0 - float(en[my, mx]) / e_all
    return (x0 + sx0 + mx + fx + app.cx_px, y0 + sy0 + my + fy + app.cy_px, best, excluded, n_foreign)


_PAIRS_PER_CHUNK = 1 << 18
_DIRECT_MAX = 60_000        # look pixels x placements below which the direct sum is the cheaper


def _robust_cost_direct(area: np.ndarray, valid: np.ndarray, app: Appearance, thr_dn: float) -> tuple:
    """`_robust_cost` by its definition: every pixel of the look at every
    placement (sliding windows, one einsum): for a small look and radius
    cheaper than the FFTs' fixed cost."""
    ph, pw = app.patch.shape
    win = np.lib.stride_tricks.sliding_window_view(area, (ph, pw))
    val = np.lib.stride_tricks.sliding_window_view(valid.astype(np.float32), (ph, pw))
    t = app.patch
    w = val * app.mask
    d = win - t
    ssd = np.einsum("ijkl,ijkl->ij", w, np.minimum(np.maximum(d, 0.0), thr_dn) ** 2 + np.minimum(d, 0.0) ** 2)
    en = np.einsum("ijkl,kl->ij", w, t * t)
    return ssd / np.maximum(en, 1e-6), en
_PAIRS_PER_FFT = 1 << 12      # pairs about as costly as one more correlation by FFT


def _robust_cost(area: np.ndarray, valid: np.ndarray, app: Appearance, thr_dn: float) -> tuple:
    """The robust match's cost at every whole-pixel placement of the look in
    `area` (the residual above its median; `valid` 0 on the foreign pixels
    and a pixel around them, else 1): with w = valid (frame) x mask (look)
    and d = area - patch,

        ssd = sum w * (min(max(d, 0), thr)^2 + min(d, 0)^2),  en = sum w * patch^2

    -> (ssd / en, en), arrays of (area rows - patch rows + 1, area cols -
    patch cols + 1); ssd / en is NaN or inf where en is 0.

    Computed exactly without visiting every pixel of the look at every
    placement: ssd = sum w * d^2 - sum over d > thr of w * (d^2 - thr^2). The
    first is three correlations of frame-side images (valid * area^2,
    valid * area, valid) with look-side templates (mask, mask * patch,
    mask * patch^2), by FFT in float64; the second only has terms where the
    frame is darker than the look by more than thr, so at a frame pixel
    above thr (few: the foreign ones are not valid) and a look pixel that
    some placement puts under a frame pixel darker than it by thr: for the
    look's most common grey levels (its sky rim) one more correlation each,
    for the other look pixels the pairs are listed and summed per placement."""
    ph, pw = app.patch.shape
    h, w = area.shape
    ch, cw = h - ph + 1, w - pw + 1
    a = area.astype(np.float64)
    va = valid * a
    n_rows, n_cols = scipy.fft.next_fast_len(h, True), scipy.fft.next_fast_len(w, True)
    ts = app.template_spectra(n_rows, n_cols)
    thr2 = thr_dn * thr_dn
    dark = (valid > 0) & (area > thr_dn)
    qy, qx = np.nonzero(dark)
    levels = app.grey_levels() if qy.size * app.mask.size >= _PAIRS_PER_FFT else ()
    images = [va * a, va, valid]
    # the clamp's correction for the look's pixels at a common grey level L
    # (the sky rim around the silhouette: many pixels, every dark frame
    # pixel darker than them by thr) is one more correlation each: of
    # valid * (d^2 - thr^2) where d = area - L > thr with mask * (patch == L)
    # (worth it where it saves more pairs than an FFT costs)
    a_max = float(a[qy, qx].max()) if qy.size else 0.0
    used = [j for j, (lv, n_lv) in enumerate(levels) if a_max - lv > thr_dn and qy.size * n_lv >= _PAIRS_PER_FFT]
    for j in used:
        d = a - levels[j][0]
        images.append(np.where(dark & (d > thr_dn), d * d - thr2, 0.0))
    spec = scipy.fft.rfft2(np.stack(images), s=(n_rows, n_cols))
    # circular correlation at a size >= the area's: the placements inside
    # the area (the ones kept) do not wrap
    e_spec = spec[2] * ts[2]
    s_spec = spec[0] * ts[0] - 2.0 * spec[1] * ts[1] + e_spec
    for i, j in enumerate(used):
        s_spec -= spec[3 + i] * app.level_spectrum(n_rows, n_cols, levels[j][0])
    cc = scipy.fft.irfft2(np.stack((s_spec, e_spec)), s=(n_rows, n_cols))[:, :ch, :cw]
    ssd, en = cc[0], cc[1]
    if qy.size:
        aq = a[qy, qx]
        t, m = app.patch, app.mask
        # a look pixel can only be in a pair if some placement puts a frame
        # pixel darker than it by thr on it: the valid frame's maximum over
        # the placements (a box dilation) against it; the levels are done
        reach = cv2.dilate((valid * area).astype(np.float32), np.ones((ch, cw), np.uint8), anchor=(0, 0),
                           borderType=cv2.BORDER_CONSTANT, borderValue=0)[:ph, :pw]
        cand = (m > 0) & (t < reach - thr_dn)
        for j in used:
            cand &= t != levels[j][0]
        py, px = np.nonzero(cand)
        if py.size:
            tp = t[py, px].astype(np.float64)
            mp = m[py, px].astype(np.float64)
            corr = np.zeros(ch * cw)
            if qy.size <= ch * cw:
                # few dark frame pixels: every (frame pixel, look pixel) pair
                step = max(1, _PAIRS_PER_CHUNK // py.size)
                for k in range(0, qy.size, step):
                    dy = qy[k:k + step, None] - py[None, :]
                    dx = qx[k:k + step, None] - px[None, :]
                    d = aq[k:k + step, None] - tp[None, :]
                    ok = (d > thr_dn) & (dy >= 0) & (dy < ch) & (dx >= 0) & (dx < cw)
                    if ok.any():
                        corr += np.bincount((dy * cw + dx)[ok], weights=((d * d - thr2) * mp)[ok],
                                            minlength=ch * cw)
            else:
                # few placements (a small radius) for many dark pixels: the
                # look pixels' frame values at each placement
                a_valid = np.where(valid > 0, a, -np.inf).ravel()
                sy, sx = np.divmod(np.arange(ch * cw), cw)
                at_shift = sy * w + sx
                at_look = py * w + px
                step = max(1, _PAIRS_PER_CHUNK // py.size)
                for k in range(0, ch * cw, step):
                    d = a_valid.take(at_shift[k:k + step, None] + at_look[None, :]) - tp[None, :]
                    d = np.maximum(d, thr_dn)       # d <= thr adds nothing
                    corr[k:k + step] = ((d * d - thr2) @ mp)
            ssd = ssd - corr.reshape(ch, cw)
    with np.errstate(divide="ignore", invalid="ignore"):
        return ssd / en, en


def unexplained_px(res: FrameResult, app: Appearance, polarity: int, u_px: float, v_px: float,
                   radius_px: float, extent_px: float, bbox: tuple | None = None,
                   foreign_sigma: float = 4.0) -> int:
    """How many pixels of a blob (inside its bbox, full-frame (x0, y0, x1,
    y1) end exclusive; None: the whole window) no placement of the target's
    look explains: the look (grey-dilated by a pixel) is placed at every whole-
    pixel shift within radius_px of (u_px, v_px), and the residual's pixels
    darker than it by `foreign_sigma` noise sigmas (and a fifth of its peak)
    farther than extent_px (each axis) from the placed centroid are counted;
    -> the smallest count (0: the blob is the target as it was, or the
    target coming out of a cloud; a bird or an aircraft touching it leaves
    its own pixels at every placement), -1 if the window is off the frame."""
    r = res.residual.get(polarity)
    if r is None:
        return -1
    img, med = r
    ph, pw = app.patch.shape
    x0, y0 = res.roi[0], res.roi[1]
    tlx, tly = u_px - x0 - app.cx_px, v_px - y0 - app.cy_px
    ix, iy = int(round(tlx)), int(round(tly))
    rr = int(math.ceil(radius_px))
    e = int(math.ceil(extent_px))
    # the window: every placement's patch and extent box
    cx, cy = int(round(app.cx_px)), int(round(app.cy_px))
    sx0 = min(ix - rr, ix + cx - e - rr) - 2
    sy0 = min(iy - rr, iy + cy - e - rr) - 2
    sx1 = max(ix + rr + pw, ix + cx + e + rr + 1) + 2
    sy1 = max(iy + rr + ph, iy + cy + e + rr + 1) + 2
    sx0, sy0 = max(sx0, 0), max(sy0, 0)
    sx1, sy1 = min(sx1, img.shape[1]), min(sy1, img.shape[0])
    if sx1 - sx0 < pw + 2 * rr or sy1 - sy0 < ph + 2 * rr:
        return -1
    area = np.maximum(img[sy0:sy1, sx0:sx1].astype(np.float32) - med, 0.0)
    sigma = res.noise_dn if res.noise_dn > 0 else 1.0
    thr = max(foreign_sigma * sigma, 0.2 * float(app.patch.max()))
    dark = area > thr
    if bbox is not None:
        inside = np.zeros_like(dark)
        bx0, by0 = max(bbox[0] - x0 - sx0, 0), max(bbox[1] - y0 - sy0, 0)
        bx1, by1 = bbox[2] - x0 - sx0, bbox[3] - y0 - sy0
        if bx1 > bx0 and by1 > by0:
            inside[by0:by1, bx0:bx1] = True
        dark &= inside
    if not dark.any():
        return 0
    own = app.own()
    H, W = area.shape
    n_dark = int(np.count_nonzero(dark))
    if extent_px <= 0:
        # every placement at once: the dark pixels minus those inside the
        # placed look's reach (where it darkens by more than thr itself, or
        # the pixel is darker than the look by no more than thr: the same
        # pixels but for a bird darker than the target over its silhouette,
        # which the look explains either way), one correlation in OpenCV
        reach = (own > thr).astype(np.float32)
        expl = cv2.matchTemplate(dark.astype(np.float32), reach, cv2.TM_CCORR)
        oy0, ox0 = iy - sy0, ix - sx0
        yy, xx = np.mgrid[0:expl.shape[0], 0:expl.shape[1]]
        ok = (xx - ox0) ** 2 + (yy - oy0) ** 2 <= radius_px * radius_px + 1e-9
        if not ok.any():
            return -1
        return int(n_dark - round(float(expl[ok].max())))
    best = None
    shifts = _shifts(rr, round(float(radius_px), 1))
    yy = xx = None
    for dx, dy in shifts:
        px, py = ix + dx - sx0, iy + dy - sy0
        if px < 0 or py < 0 or px + pw > W or py + ph > H:
            continue
        if extent_px <= 0:
            # the dark pixels minus those the placed look explains
            n = n_dark - int(np.count_nonzero(dark[py:py + ph, px:px + pw]
                                              & (area[py:py + ph, px:px + pw] - own <= thr)))
        else:
            if yy is None:
                yy, xx = np.mgrid[0:H, 0:W]
            f = dark.copy()
            sub = area[py:py + ph, px:px + pw] - own
            f[py:py + ph, px:px + pw] &= sub > thr
            ccx, ccy = px + app.cx_px, py + app.cy_px
            f &= (np.abs(xx - ccx) > extent_px) | (np.abs(yy - ccy) > extent_px)
            n = int(np.count_nonzero(f))
        if best is None or n < best:
            best = n
            if n == 0:
                return 0
    return -1 if best is None else best
