"""Compiled (numba) blob refinement of ``detection`` (``refine_blob``: colour mask, connected
components and the soft-weighted centroid of the blob nearest a predicted centre).
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def refine_blob(hsv, cu, cv, thr, out):
    """The blob nearest (cu, cv) in an HSV window (``refine_reference`` of
    tests/estimation/references.py, with cv2 and numpy): colour mask, 8-connected components
    (raster order), the nearest one passing the area and fill tests, then its centroid weighted
    by the soft saturation membership over its box grown by 2 px, restricted to pixels next to
    the blob. thr: hue_max, hue_min_wrap, sat_min, sat_full, val_min, min_area, max_area,
    min_fill. Writes (u, v, area) in window pixels into out; returns False when there is no
    blob."""
    hue_max, hue_wrap, sat_min, sat_full, val_min = thr[0], thr[1], thr[2], thr[3], thr[4]
    min_area, max_area, min_fill = thr[5], thr[6], thr[7]
    H, W = hsv.shape[0], hsv.shape[1]
    mask = np.zeros((H, W), np.bool_)
    count = 0
    for i in range(H):
        for j in range(W):
            h, s, v = hsv[i, j, 0], hsv[i, j, 1], hsv[i, j, 2]
            if (h <= hue_max or h >= hue_wrap) and s >= sat_min and v >= val_min:
                mask[i, j] = True
                count += 1
    if count < min_area:
        return False
    labels = np.zeros((H, W), np.int32)
    stack = np.empty((count, 2), np.int64)
    n_lab = 0
    best, best_d2 = 0, np.inf
    bx0 = by0 = bx1 = by1 = 0
    for i in range(H):
        for j in range(W):
            if not mask[i, j] or labels[i, j] != 0:
                continue
            n_lab += 1
            labels[i, j] = n_lab
            top = 0
            stack[0, 0], stack[0, 1] = i, j
            top = 1
            area = 0
            sy = sx = 0.0
            y0, y1, x0, x1 = i, i, j, j
            while top > 0:
                top -= 1
                y, x = stack[top, 0], stack[top, 1]
                area += 1
                sy += y
                sx += x
                y0, y1, x0, x1 = min(y0, y), max(y1, y), min(x0, x), max(x1, x)
                for dy in range(-1, 2):
                    yy = y + dy
                    if yy < 0 or yy >= H:
                        continue
                    for dx in range(-1, 2):
                        xx = x + dx
                        if xx < 0 or xx >= W or not mask[yy, xx] or labels[yy, xx] != 0:
                            continue
                        labels[yy, xx] = n_lab
                        stack[top, 0], stack[top, 1] = yy, xx
                        top += 1
            fill = area / ((x1 - x0 + 1) * (y1 - y0 + 1))
            if area < min_area or area > max_area or fill < min_fill:
                continue
            d2 = (sx / area - cu) ** 2 + (sy / area - cv) ** 2
            if d2 < best_d2:
                best, best_d2 = n_lab, d2
                bx0, by0, bx1, by1 = x0, y0, x1, y1
                out[2] = area
    if best == 0:
        return False
    xa, ya = max(bx0 - 2, 0), max(by0 - 2, 0)
    xb, yb = min(bx1 + 3, W), min(by1 + 3, H)
    c0 = sat_min - 40.0
    scale = 1.0 / (sat_full - sat_min + 40.0)
    total = su = sv = 0.0
    for y in range(ya, yb):
        for x in range(xa, xb):
            h, s, v = hsv[y, x, 0], hsv[y, x, 1], hsv[y, x, 2]
            if not ((h <= hue_max or h >= hue_wrap) and v >= val_min):
                continue
            near = False
            for yy in range(max(y - 1, ya), min(y + 2, yb)):
                for xx in range(max(x - 1, xa), min(x + 2, xb)):
                    if labels[yy, xx] == best:
                        near = True
            if not near:
                continue
            wgt = min(max((s - c0) * scale, 0.0), 1.0)
            total += wgt
            su += wgt * x
            sv += wgt * y
    if total <= 0.0:
        return False
    out[0], out[1] = su / total, sv / total
    return True
