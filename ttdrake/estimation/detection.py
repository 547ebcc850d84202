"""Ball detection in one camera image by colour thresholding (HSV), blobs and a sub-pixel centre.

Two modes:

- search: the whole image, subsampled by ``search_stride`` (the ball is still several pixels
  wide at the coarse scale), gives coarse blobs; only their cores (coarse pixels with at least
  ``search_core_min`` orange pixels in the ``search_core_box`` square around them; sensor noise
  makes hundreds of isolated single-pixel blobs, which have none) are refined at full
  resolution;
- tracking: only regions of interest around predicted pixel positions are examined.

Refinement crops a window around a blob, thresholds it in HSV (orange: hue, high saturation,
enough brightness) and returns the centroid weighted by a soft saturation membership, so that
pixels the ball only partly covers (edges, motion blur) count partly: the centre is sub-pixel.

Images are RGB or RGBA uint8 arrays (H, W, 3 or 4; alpha ignored, the image never copied
whole). Pixel coordinates follow OpenCV (u right, v down, origin at the centre of the top-left
pixel) in the camera's distorted image.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ttdrake.estimation import detection_kernels as dk


@dataclass(frozen=True)
class DetectorConfig:
    """Thresholds of the colour detector."""

    hue_max: int = 22  # OpenCV hue (0..180): orange is about 10..20; 0..hue_max accepted
    hue_min_wrap: int = 175  # hues >= this (deep red wrapping around 0) accepted too
    sat_min: int = 150  # 0..255, hard threshold; skin (about 100) and grey fail it
    sat_full: int = 210  # 0..255, saturation at which a pixel counts fully in the centroid
    val_min: int = 60  # 0..255, too dark pixels are rejected
    min_area_px: float = 4.0  # px^2 at full resolution, smaller blobs are noise
    max_area_px: float = 4000.0  # px^2, larger blobs are not a ball
    min_fill: float = 0.45  # blob area / bounding-box area (a disc fills pi/4 = 0.79)
    search_stride: int = 2  # subsampling of the whole-image search
    refine_half: int = 12  # px, half size of the refinement window (at least)
    max_candidates: int = 6  # blobs returned per image, largest first
    search_core: bool = True  # whole-image search on blob cores only (False: on every blob)
    search_core_box: int = 3  # coarse px, window of the core test
    search_core_min: int = 4  # coarse pixels of the window that must pass the colour test


@dataclass(frozen=True)
class Detection:
    """One ball candidate in an image."""

    u: float  # px, sub-pixel centre (distorted image)
    v: float  # px
    area: float  # px^2, thresholded blob area
    radius: float  # px, equivalent-disc radius sqrt(area / pi)

    @property
    def uv(self) -> np.ndarray:
        return np.array([self.u, self.v])


def _orange_mask_u8(hsv: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """The orange mask (0 / 255, uint8) of an HSV image by cv2.inRange (inclusive bounds)."""
    low = cv2.inRange(hsv, (0, cfg.sat_min, cfg.val_min), (cfg.hue_max, 255, 255))
    if cfg.hue_min_wrap <= 255:
        high = cv2.inRange(hsv, (cfg.hue_min_wrap, cfg.sat_min, cfg.val_min), (255, 255, 255))
        cv2.bitwise_or(low, high, dst=low)
    return low


def hsv_window(
    image: np.ndarray, u: float, v: float, half: int
) -> tuple[np.ndarray, int, int] | None:
    """The HSV pixels (cv2) of the window of half size ``half`` px around (u, v), clipped to the
    image, with its corner (u0, v0); None where fewer than 3 x 3 pixels remain."""
    H, W = image.shape[:2]
    u0, v0 = max(int(u) - half, 0), max(int(v) - half, 0)
    u1, v1 = min(int(u) + half + 1, W), min(int(v) + half + 1, H)
    if u1 - u0 < 3 or v1 - v0 < 3:
        return None
    return cv2.cvtColor(image[v0:v1, u0:u1], cv2.COLOR_RGB2HSV), u0, v0


def refine(
    image: np.ndarray, u: float, v: float, half: int, cfg: DetectorConfig
) -> Detection | None:
    """The blob nearest (u, v) within the window of half size ``half`` px, or None. The HSV
    window comes from cv2; the mask, components and centroid from
    ``detection_kernels.refine_blob`` (the computation of ``refine_reference`` in
    tests/estimation/references.py: cv2 components and numpy weights)."""
    window = hsv_window(image, u, v, half)
    if window is None:
        return None
    hsv, u0, v0 = window
    out = np.empty(3)
    if not dk.refine_blob(hsv, u - u0, v - v0, _thresholds(cfg), out):
        return None
    area = float(out[2])
    return Detection(
        u=float(out[0]) + u0, v=float(out[1]) + v0, area=area, radius=float(np.sqrt(area / np.pi))
    )


def _thresholds(cfg: DetectorConfig) -> np.ndarray:
    thr = _THRESHOLDS.get(cfg)
    if thr is None:
        thr = _THRESHOLDS[cfg] = np.array(
            [
                cfg.hue_max,
                cfg.hue_min_wrap,
                cfg.sat_min,
                cfg.sat_full,
                cfg.val_min,
                cfg.min_area_px,
                cfg.max_area_px,
                cfg.min_fill,
            ],
            dtype=float,
        )
    return thr


_THRESHOLDS: dict[DetectorConfig, np.ndarray] = {}


def _subsample(image: np.ndarray, s: int) -> np.ndarray:
    """image[::s, ::s] as a contiguous array (cv2.resize with nearest neighbour picks exactly
    those pixels when s divides the size, and is several times faster than the strided copy)."""
    H, W = image.shape[:2]
    if s == 1:
        return image
    if H % s == 0 and W % s == 0:
        return cv2.resize(image, (W // s, H // s), interpolation=cv2.INTER_NEAREST)
    return np.ascontiguousarray(image[::s, ::s])


def _blob_candidates(mask: np.ndarray, s: int, cfg: DetectorConfig) -> list:
    """Refinement windows (u, v, half) on every coarse blob, largest first (exhaustive: with
    sensor noise most are single noise pixels)."""
    n, _, stats, centroids = cv2.connectedComponentsWithStats(mask, connectivity=8)
    order = np.argsort(-stats[1:, cv2.CC_STAT_AREA]) + 1 if n > 1 else []
    out = []
    for k in order[: 3 * cfg.max_candidates]:
        area = stats[k, cv2.CC_STAT_AREA] * s * s
        if area > cfg.max_area_px or area < max(cfg.min_area_px / 2, 1.0):
            continue
        half = int(max(cfg.refine_half, 2 * np.sqrt(area)))
        out.append((centroids[k][0] * s, centroids[k][1] * s, half))
    return out


def _core(mask: np.ndarray, cfg: DetectorConfig) -> np.ndarray:
    """255 where the square around a coarse pixel holds enough orange pixels."""
    k, m = cfg.search_core_box, cfg.search_core_min
    ones = cv2.boxFilter(
        cv2.threshold(mask, 0, 1, cv2.THRESH_BINARY)[1],
        -1,
        (k, k),
        normalize=False,
        borderType=cv2.BORDER_REPLICATE,  # a ball cut by the image edge keeps its core
    )
    return cv2.threshold(ones, m - 1, 255, cv2.THRESH_BINARY)[1]


def _core_candidates(mask: np.ndarray, s: int, cfg: DetectorConfig) -> list:
    """Refinement windows (u, v, half) on the cores of the coarse blobs, largest first.

    A core pixel has at least ``search_core_min`` orange pixels in the ``search_core_box``
    square around it: a ball (several coarse pixels across) has a core, the isolated noise
    pixels that pass the colour test have none. The few core pixels are
    grouped greedily (within ``refine_half`` px of a group's first pixel); a mask with many core
    pixels (a large orange object) is labelled by connected components instead.
    """
    core = _core(mask, cfg)
    pts = cv2.findNonZero(core)
    if pts is None:
        return []
    pts = pts.reshape(-1, 2).astype(float)  # (x, y) coarse px, sorted by row
    # the box sum at a pixel covers [p - k // 2, p - k // 2 + k - 1]: its centre
    pts += 0.5 * (cfg.search_core_box - 1) - cfg.search_core_box // 2
    if len(pts) > 400:
        n, _, stats, centroids = cv2.connectedComponentsWithStats(core, connectivity=8)
        sh = 0.5 * (cfg.search_core_box - 1) - cfg.search_core_box // 2
        groups = [
            (float(stats[k, cv2.CC_STAT_AREA]), centroids[k][0] + sh, centroids[k][1] + sh)
            for k in range(1, n)
        ]
    else:
        r2 = (cfg.refine_half / s) ** 2
        seeds: list[list[float]] = []  # [x0, y0, count, sum x, sum y]
        for x, y in pts:
            for g in seeds:
                if (x - g[0]) ** 2 + (y - g[1]) ** 2 <= r2:
                    g[2] += 1.0
                    g[3] += x
                    g[4] += y
                    break
            else:
                seeds.append([x, y, 1.0, x, y])
        groups = [(g[2], g[3] / g[2], g[4] / g[2]) for g in seeds]
    groups.sort(key=lambda g: -g[0])
    out = []
    for count, x, y in groups[: 3 * cfg.max_candidates]:
        area = (np.sqrt(count) + 1.0) ** 2 * s * s  # px^2, the blob around its core
        if area > 2.0 * cfg.max_area_px:
            continue
        half = int(max(cfg.refine_half, 2 * np.sqrt(area)))
        out.append((x * s, y * s, half))
    return out


def detect(
    image: np.ndarray | None,
    cfg: DetectorConfig,
    rois: list[tuple[float, float, float]] | None = None,
) -> list[Detection]:
    """Ball candidates in an RGB(A) image (largest first); [] for a missing (dropped) frame.

    ``rois``: (u, v, half_size) windows to search when tracking; None searches the whole image.
    """
    if image is None or image.size == 0:
        return []
    found: list[Detection] = []
    if rois is not None:
        for u, v, half in rois:
            d = refine(image, u, v, int(max(half, cfg.refine_half)), cfg)
            if d is not None:
                found.append(d)
    else:
        s = max(int(cfg.search_stride), 1)
        hsv = cv2.cvtColor(_subsample(image, s), cv2.COLOR_RGB2HSV)
        mask = _orange_mask_u8(hsv, cfg)
        if cfg.search_core:
            cands = _core_candidates(mask, s, cfg)
        else:
            cands = _blob_candidates(mask, s, cfg)
        for u, v, half in cands:
            d = refine(image, u, v, half, cfg)
            if d is not None:
                found.append(d)
    # drop duplicates (two windows on the same blob)
    unique: list[Detection] = []
    for d in sorted(found, key=lambda d: -d.area):
        if all((d.u - e.u) ** 2 + (d.v - e.v) ** 2 > 4.0 for e in unique):
            unique.append(d)
    return unique[: cfg.max_candidates]
