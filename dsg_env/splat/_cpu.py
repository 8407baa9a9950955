"""Fast CPU backend: tiled front-to-back compositing with hand-written numba forward/backward kernels.

The projection (EWA, 2D covariance, conic) is the fused kernel pair of ``_cpu_project.py``
(``_torch_ref.project_gaussians`` by autograd when ``Ks`` requires grad); the compositing runs
here, inside :class:`_RasterizeToPixels` (a ``torch.autograd.Function``).

Layout: the image is cut into ``tile_size`` square tiles; each tile holds the ids of the Gaussians
whose footprint box meets it, front to back (binning walks the Gaussians in depth order). A tile is
one ``prange`` job. Within a tile the loop runs Gaussian-outer over the pixels of the Gaussian's box
only, keeping per-pixel transmittance, so small footprints cost only their own pixels. The backward
walks each tile's list back to front (gsplat's scheme: transmittance recovered by division), writes
one gradient row per (tile, Gaussian) pair, then a reduction sums the rows per Gaussian — no races.
Each box row is cut to the span where sigma <= log(o / 1/255) (the roots of the row's quadratic) when the
box reaches far outside the ellipse, and ``exp(-sigma)`` follows the pixels by a multiplicative recurrence
(sigma is quadratic: the ratio to the next pixel changes by a constant factor), re-anchored by ``exp`` every
EXP_ANCHOR steps; that drops ~2/3 of the exp calls and leaves the floats within ~1e-13 relative of ``exp``.
When a gradient is wanted, the forward keeps ``exp(-sigma)`` of every pixel each pair contributes to
(-1 elsewhere, one float64 per box pixel of a pair) and the backward reads it instead of recomputing the
exponential and its tests: the same floats, a third less backward time on mapping renders.
Arithmetic inside the kernels is float64 (``fastmath``: reassociation only changes the last bits;
the tests hold it to the reference at 1e-9 in float64). Kernels are compiled once per machine (``cache=True``).
"""

from __future__ import annotations

import math
import os

import numba as nb
import numpy as np
import torch
from torch import Tensor

from dsg_env.splat._torch_ref import ALPHA_MAX, ALPHA_MIN, T_MIN, Projection

# numba tries TBB first; open3d (imported by the simulator and mapping) loads an older libtbb
# (TBB_INTERFACE_VERSION 12050 < 12060) into the process, so that attempt fails with a NumbaWarning
# before numba falls back. Ask for OpenMP, then numba's own workqueue, before the prange kernels
# below first run (the layer is chosen at the first parallel launch). Each prange iteration writes
# its own outputs, so the layer does not change results. NUMBA_THREADING_LAYER(_PRIORITY) set in the
# environment still wins.
if not {"NUMBA_THREADING_LAYER", "NUMBA_THREADING_LAYER_PRIORITY"} & set(os.environ):
    nb.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]

__all__ = ["rasterize_cpu", "warmup"]


@nb.njit(cache=True)
def _pixel_bboxes(means2d, radii, width, height):  # pragma: no cover - numba
    """:func:`~dsg_env.splat._torch_ref.pixel_bboxes` (the same float64 operations, in one pass)."""
    C, N = radii.shape[0], radii.shape[1]
    box = np.zeros((C, N, 4), np.int64)
    for c in range(C):
        for g in range(N):
            rx, ry = radii[c, g, 0], radii[c, g, 1]
            if rx <= 0 or ry <= 0:
                continue
            mx, my = np.float64(means2d[c, g, 0]), np.float64(means2d[c, g, 1])
            box[c, g, 0] = int(min(max(math.ceil(mx - rx - 0.5), 0.0), width))
            box[c, g, 1] = int(min(max(math.floor(mx + rx - 0.5) + 1, 0.0), width))
            box[c, g, 2] = int(min(max(math.ceil(my - ry - 0.5), 0.0), height))
            box[c, g, 3] = int(min(max(math.floor(my + ry - 0.5) + 1, 0.0), height))
    return box


@nb.njit(cache=True)
def _radix_order(keys, ids, nbits):  # pragma: no cover - numba
    """``ids`` stably sorted by the unsigned ``keys`` (least-significant-digit radix sort, 11-bit digits)."""
    n = ids.shape[0]
    a = ids.copy()
    k = keys.copy()
    b = np.empty_like(a)
    kb = np.empty_like(k)
    for shift in range(0, nbits, 11):
        cnt = np.zeros(2049, np.int64)
        for i in range(n):
            cnt[((k[i] >> np.uint64(shift)) & np.uint64(2047)) + 1] += 1
        if cnt.max() == n:  # one digit value: the pass would not move anything
            continue
        for d in range(2048):
            cnt[d + 1] += cnt[d]
        for i in range(n):
            d = (k[i] >> np.uint64(shift)) & np.uint64(2047)
            pos = cnt[d]
            b[pos] = a[i]
            kb[pos] = k[i]
            cnt[d] = pos + 1
        a, b = b, a
        k, kb = kb, k
    return a


def _sort_keys(x: np.ndarray) -> tuple[np.ndarray, int]:
    """Unsigned keys ordered like the finite floats ``x`` (``-0.0`` = ``0.0``), and their width in bits."""
    x = x + x.dtype.type(0.0)  # -0.0 + 0.0 = +0.0: the two zeros compare equal in a sort
    if x.dtype == np.float32:
        u = x.view(np.uint32).astype(np.uint64)
        sign, nbits = np.uint64(1 << 31), 32
    else:
        u = np.ascontiguousarray(x, np.float64).view(np.uint64)
        sign, nbits = np.uint64(1 << 63), 64
    mask = np.uint64((1 << nbits) - 1)
    return np.where(u & sign, ~u & mask, u | sign), nbits


def _depth_orders(depths: np.ndarray, radii: np.ndarray) -> list[np.ndarray]:
    """:func:`~dsg_env.splat._torch_ref.depth_order` on numpy arrays: the same stable order (a radix sort on the
    depths' bit patterns, ~10x faster than numpy's stable argsort at 20k)."""
    out = []
    for c in range(depths.shape[0]):
        ids = np.flatnonzero((radii[c, :, 0] > 0) & (radii[c, :, 1] > 0))
        keys, nbits = _sort_keys(depths[c, ids])
        out.append(_radix_order(keys, ids, nbits))
    return out


@nb.njit(cache=True)
def _bin_tiles(order_flat, cam_start, boxes, tile_size, ntx, nty):  # pragma: no cover - numba
    n_tiles = ntx * nty
    C = cam_start.shape[0] - 1
    counts = np.zeros(C * n_tiles + 1, np.int64)
    for c in range(C):
        for k in range(cam_start[c], cam_start[c + 1]):
            g = order_flat[k]
            x0, x1, y0, y1 = boxes[c, g, 0], boxes[c, g, 1], boxes[c, g, 2], boxes[c, g, 3]
            if x1 <= x0 or y1 <= y0:
                continue
            for ty in range(y0 // tile_size, (y1 - 1) // tile_size + 1):
                for tx in range(x0 // tile_size, (x1 - 1) // tile_size + 1):
                    counts[c * n_tiles + ty * ntx + tx + 1] += 1
    offsets = np.cumsum(counts)
    fill = offsets[:-1].copy()
    ids = np.empty(offsets[-1], np.int32)
    for c in range(C):
        for k in range(cam_start[c], cam_start[c + 1]):
            g = order_flat[k]
            x0, x1, y0, y1 = boxes[c, g, 0], boxes[c, g, 1], boxes[c, g, 2], boxes[c, g, 3]
            if x1 <= x0 or y1 <= y0:
                continue
            for ty in range(y0 // tile_size, (y1 - 1) // tile_size + 1):
                for tx in range(x0 // tile_size, (x1 - 1) // tile_size + 1):
                    t = c * n_tiles + ty * ntx + tx
                    ids[fill[t]] = g
                    fill[t] += 1
    return offsets, ids


@nb.njit(inline="always", cache=True)
def _tile_rect(job, per_cam, ntx, tile_size, width, height):  # pragma: no cover - numba
    """``(camera, px0, py0, px1, py1)``: the camera and the pixel rectangle of tile job ``job``."""
    t = job % per_cam
    px0 = (t % ntx) * tile_size
    py0 = (t // ntx) * tile_size
    return job // per_cam, px0, py0, min(px0 + tile_size, width), min(py0 + tile_size, height)


@nb.njit(parallel=True, cache=True)
def _pair_pixels(boxes, offsets, ids, width, height, tile_size, ntx):  # pragma: no cover - numba
    """``[n_isects + 1]`` start of each (tile, Gaussian) pair's pixels (its box within the tile, row-major)."""
    n_tiles = offsets.shape[0] - 1
    per_cam = n_tiles // boxes.shape[0]
    size = np.zeros(ids.shape[0] + 1, np.int64)
    for job in nb.prange(n_tiles):
        c, px0, py0, px1, py1 = _tile_rect(job, per_cam, ntx, tile_size, width, height)
        for j in range(offsets[job], offsets[job + 1]):
            g = ids[j]
            w = min(boxes[c, g, 1], px1) - max(boxes[c, g, 0], px0)
            h = min(boxes[c, g, 3], py1) - max(boxes[c, g, 2], py0)
            size[j + 1] = w * h if w > 0 and h > 0 else 0
    return np.cumsum(size)


# Within a box row the pixels a Gaussian can reach (sigma <= sig_max) form one interval: the roots of the
# row's quadratic in dx, widened by SPAN_SLACK in sigma and in pixels so that rounding never drops a pixel
# the per-pixel test would keep (that test still decides).
SPAN_SLACK = 1e-6
# exp(-sigma) along a row by the recurrence exp(-sigma(dx - 1)) = exp(-sigma(dx)) r, r' = r exp(-ca)
# (sigma is quadratic in dx), anchored by a direct exp every EXP_ANCHOR pixels: a rounding error
# below ~EXP_ANCHOR^2 ulp (< 1e-13 relative), a third of the forward's time without the exp per pixel.
EXP_ANCHOR = 16
# a pair's recurrence runs over whole box rows when sigma stays below this on its box (exp(-200) ~ 1e-87: no
# underflow), else over the row spans (a thin tilted ellipse's box corners reach sigma ~ 1e3): the spans' sqrt
# per row cost more than the box pixels they skip for small boxes
SPAN_SIGMA = 200.0


@nb.njit(inline="always", cache=True, fastmath=True, error_model="numpy")
def _row_span(mx, dy, ca, cb, cc, sig_max, bounded, bx0, bx1):  # pragma: no cover - numba
    """``[x0, x1)``: the pixels of box columns ``[bx0, bx1)`` in the row at ``dy`` that may have sigma <= sig_max."""
    if not bounded:
        return bx0, bx1
    bq = cb * dy
    # 0.5 ca dx^2 + bq dx + 0.5 cc dy^2 <= sig: dx = (-bq +- sqrt(disc)) / ca, and px = mx - 0.5 - dx
    disc = bq * bq - ca * (cc * dy * dy - 2.0 * (sig_max + SPAN_SLACK))
    if disc < 0.0:
        return bx0, bx0
    sq = math.sqrt(disc)
    lo = math.ceil(mx - 0.5 + (bq - sq) / ca - SPAN_SLACK)
    hi = math.floor(mx - 0.5 + (bq + sq) / ca + SPAN_SLACK) + 1.0
    x0 = bx0 if lo <= bx0 else (bx1 if lo >= bx1 else int(lo))
    x1 = bx1 if hi >= bx1 else (x0 if hi <= x0 else int(hi))
    return x0, x1


# the recurrence runs where the conic's entries are at most REC_MAX (its ratios stay within exp(+-REC_MAX)
# per pixel; eps2d = 0.3 bounds them by 3.4), else exp per pixel
REC_MAX = 30.0


@nb.njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def _gauss_consts(conics, opac, boxes, alpha_min):  # pragma: no cover - numba
    """``[C, N, 8]`` per drawn Gaussian: sig_max (inf: unbounded), bounded flag, recurrence flag, exp(-a),
    exp(-b), exp(-c), 1 / exp(-a), 1 / exp(-b) of its conic (a, b, c)."""
    C, N = conics.shape[0], conics.shape[1]
    out = np.zeros((C, N, 8))
    for g in nb.prange(N):
        for c in range(C):
            if boxes[c, g, 1] <= boxes[c, g, 0] or boxes[c, g, 3] <= boxes[c, g, 2]:
                continue  # in no tile
            ca = np.float64(conics[c, g, 0])
            cb = np.float64(conics[c, g, 1])
            cc = np.float64(conics[c, g, 2])
            o = np.float64(opac[c, g])
            bounded = alpha_min > 0 and o > 0
            out[c, g, 0] = math.log(o / alpha_min) if bounded else np.inf
            out[c, g, 1] = 1.0 if bounded else 0.0
            if bounded and ca <= REC_MAX and cc <= REC_MAX and abs(cb) <= REC_MAX:
                out[c, g, 2] = 1.0
                out[c, g, 3] = math.exp(-ca)
                out[c, g, 4] = math.exp(-cb)
                out[c, g, 5] = math.exp(-cc)
                out[c, g, 6] = 1.0 / out[c, g, 3]
                out[c, g, 7] = 1.0 / out[c, g, 4]
    return out


@nb.njit(inline="always", cache=True, fastmath=True, error_model="numpy")
def _cursor_step(vis, r, other, e_r, e_cross):  # pragma: no cover - numba
    """The cursor one pixel on along an axis: ``exp(-sigma)`` times that axis' ratio ``r``, which changes by
    ``e_r`` (exp of the conic's entry of that axis), the other axis' ratio by ``e_cross`` (exp(-b))."""
    return vis * r, r * e_r, other * e_cross


# features composited in a loop of fixed length KPAD when there are at most KPAD of them (zero-padded:
# unrolled, no runtime trip count), else in a loop over K
KPAD = 8


@nb.njit(inline="always", cache=True, fastmath=True, error_model="numpy")
def _blend(p, q, vis, sigma, sig_max, o, alpha_min, t_min, keep, K, col, lg, jl, done, trans, acc, acc_lab, lst,
           vis_px):  # pragma: no cover - numba
    """Composite one Gaussian (``exp(-sigma) = vis``) into tile pixel ``p``; 1 if the pixel just saturated, else 0."""
    if done[p] or sigma < 0.0 or sigma > sig_max:
        return 0
    alpha = min(ALPHA_MAX, o * vis)
    if alpha < alpha_min:
        return 0
    next_t = trans[p] * (1.0 - alpha)
    if next_t <= t_min:
        done[p] = True
        return 1
    if keep:
        vis_px[q] = vis
    w = alpha * trans[p]
    if K <= KPAD:
        for k in range(KPAD):
            acc[p, k] += col[k] * w
    else:
        for k in range(K):
            acc[p, k] += col[k] * w
    if lg >= 0:  # its one-hot label channel: weight 1 there, 0 in the others
        acc_lab[p, lg] += w
    trans[p] = next_t
    lst[p] = jl
    return 0


@nb.njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def _forward(means2d, conics, opac, colors, labels, boxes, offsets, ids, width, height, tile_size, ntx,
             alpha_min, t_min, lab_at, out, t_final, last, pair_px, vis_px, gconst):  # pragma: no cover - numba
    K = colors.shape[2]
    n_lab = out.shape[3] - K  # out: the K features with the n_lab label channels in before feature lab_at
    n_tiles = offsets.shape[0] - 1
    per_cam = n_tiles // out.shape[0]
    keep = vis_px.shape[0] > 0  # store exp(-sigma) of every contributing pixel for the backward (the rest -1)
    for job in nb.prange(n_tiles):
        c, px0, py0, px1, py1 = _tile_rect(job, per_cam, ntx, tile_size, width, height)
        tw = px1 - px0
        npix = tw * (py1 - py0)
        trans = np.ones(npix)
        acc = np.zeros((npix, max(K, KPAD)))
        acc_lab = np.zeros((npix, n_lab))
        done = np.zeros(npix, np.bool_)
        lst = np.zeros(npix, np.int32)
        col = np.zeros(max(K, KPAD))
        ndone = 0
        start = offsets[job]
        for j in range(start, offsets[job + 1]):
            if ndone == npix:
                break
            g = ids[j]
            bx0 = max(boxes[c, g, 0], px0)
            bx1 = min(boxes[c, g, 1], px1)
            by0 = max(boxes[c, g, 2], py0)
            by1 = min(boxes[c, g, 3], py1)
            mx = np.float64(means2d[c, g, 0])
            my = np.float64(means2d[c, g, 1])
            ca = np.float64(conics[c, g, 0])
            cb = np.float64(conics[c, g, 1])
            cc = np.float64(conics[c, g, 2])
            o = np.float64(opac[c, g])
            lg = labels[g]
            jl = np.int32(j - start + 1)
            if keep:  # -1: no contribution (in the parallel kernel, not a serial np.full of every block)
                for q in range(pair_px[j], pair_px[j + 1]):
                    vis_px[q] = -1.0
            for k in range(K):
                col[k] = colors[c, g, k]
            # o exp(-sigma) >= alpha_min  <=>  sigma <= log(o / alpha_min): only the row spans inside the ellipse
            sig_max = gconst[c, g, 0]
            bounded = gconst[c, g, 1] > 0.0
            rec = gconst[c, g, 2] > 0.0
            eca, ecb, ecc, ieca, iecb = gconst[c, g, 3], gconst[c, g, 4], gconst[c, g, 5], gconst[c, g, 6], gconst[c, g, 7]
            q0 = pair_px[j] - by0 * (bx1 - bx0) - bx0
            # sigma is convex: its largest value on the clipped box is at a corner pixel; below SPAN_SIGMA the
            # recurrence runs over whole box rows (exp(-sigma) far from under/overflow), else over the spans
            use_span = not rec
            if rec:
                dxa = mx - (bx0 + 0.5)
                dxb = mx - (bx1 - 0.5)
                dya = my - (by0 + 0.5)
                dyb = my - (by1 - 0.5)
                s_aa = 0.5 * (ca * dxa * dxa + cc * dya * dya) + cb * dxa * dya
                s_ab = 0.5 * (ca * dxa * dxa + cc * dyb * dyb) + cb * dxa * dyb
                s_ba = 0.5 * (ca * dxb * dxb + cc * dya * dya) + cb * dxb * dya
                s_bb = 0.5 * (ca * dxb * dxb + cc * dyb * dyb) + cb * dxb * dyb
                use_span = max(max(s_aa, s_ab), max(s_ba, s_bb)) > SPAN_SIGMA
            # the cursor: exp(-sigma) at pixel (ux, uy) and its ratios to the pixel right (urat) and below (udn)
            have = False
            ux = 0
            uy = 0
            steps = 0
            uvis = 0.0
            urat = 0.0
            udn = 0.0
            for py in range(by0, by1):
                dy = my - (py + 0.5)
                row = (py - py0) * tw - px0
                qrow = q0 + py * (bx1 - bx0)
                x0, x1 = _row_span(mx, dy, ca, cb, cc, sig_max, bounded, bx0, bx1) if use_span else (bx0, bx1)
                if x1 <= x0:
                    continue
                if rec:
                    if have and steps < EXP_ANCHOR:  # walk the cursor to the span's first pixel
                        while uy < py:
                            uvis, udn, urat = _cursor_step(uvis, udn, urat, ecc, ecb)
                            uy += 1
                            steps += 1
                        while ux < x0:
                            uvis, urat, udn = _cursor_step(uvis, urat, udn, eca, ecb)
                            ux += 1
                            steps += 1
                        while ux > x0:
                            urat *= ieca
                            uvis /= urat
                            udn *= iecb
                            ux -= 1
                            steps += 1
                    else:
                        dx = mx - (x0 + 0.5)
                        uvis = math.exp(-(0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy))
                        urat = math.exp(ca * dx + cb * dy - 0.5 * ca)
                        udn = math.exp(cc * dy + cb * dx - 0.5 * cc)
                        ux = x0
                        uy = py
                        steps = 0
                        have = True
                vis = uvis
                rat = urat
                for cs in range(x0, x1, EXP_ANCHOR):  # (no call inside the pixel loops of the recurrence)
                    ce = min(cs + EXP_ANCHOR, x1)
                    if not rec:
                        for px in range(cs, ce):
                            dx = mx - (px + 0.5)
                            sigma = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                            ndone += _blend(row + px, qrow + px, math.exp(-sigma), sigma, sig_max, o, alpha_min, t_min,
                                            keep, K, col, lg, jl, done, trans, acc, acc_lab, lst, vis_px)
                        continue
                    if cs > x0:
                        dx = mx - (cs + 0.5)
                        vis = math.exp(-(0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy))
                        rat = math.exp(ca * dx + cb * dy - 0.5 * ca)
                    for px in range(cs, ce):
                        dx = mx - (px + 0.5)
                        sigma = 0.5 * (ca * dx * dx + cc * dy * dy) + cb * dx * dy
                        ndone += _blend(row + px, qrow + px, vis, sigma, sig_max, o, alpha_min, t_min, keep, K, col,
                                        lg, jl, done, trans, acc, acc_lab, lst, vis_px)
                        vis *= rat
                        rat *= eca
        for py in range(py0, py1):
            for px in range(px0, px1):
                p = (py - py0) * tw + (px - px0)
                for k in range(K):
                    out[c, py, px, k if k < lab_at else k + n_lab] = acc[p, k]
                for k in range(n_lab):
                    out[c, py, px, lab_at + k] = acc_lab[p, k]
                t_final[c, py, px] = trans[p]
                last[c, py, px] = lst[p]


@nb.njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def _backward(means2d, conics, opac, colors, labels, boxes, offsets, ids, width, height, tile_size, ntx,
              t_final, last, lab_at, v_render, v_alpha, g_pairs, pair_px, vis_px):  # pragma: no cover - numba
    K = colors.shape[2]
    n_lab = v_render.shape[3] - K  # v_render: the forward's layout
    n_tiles = offsets.shape[0] - 1
    per_cam = n_tiles // t_final.shape[0]
    for job in nb.prange(n_tiles):
        c, px0, py0, px1, py1 = _tile_rect(job, per_cam, ntx, tile_size, width, height)
        tw = px1 - px0
        npix = tw * (py1 - py0)
        trans = np.empty(npix)
        tfin = np.empty(npix)
        lst = np.empty(npix, np.int32)
        va = np.empty(npix)
        vo = np.empty((npix, K))
        vl = np.empty((npix, n_lab))
        # sum over channels of (colour composited behind the current Gaussian) x (its output gradient): the
        # d/d alpha term of every channel at once, so a one-hot label costs one channel, not n_lab
        behind = np.zeros(npix)
        max_last = 0
        for py in range(py0, py1):
            for px in range(px0, px1):
                p = (py - py0) * tw + (px - px0)
                trans[p] = t_final[c, py, px]
                tfin[p] = t_final[c, py, px]
                lst[p] = last[c, py, px]
                max_last = max(max_last, lst[p])
                va[p] = v_alpha[c, py, px]
                for k in range(K):
                    vo[p, k] = v_render[c, py, px, k if k < lab_at else k + n_lab]
                for k in range(n_lab):
                    vl[p, k] = v_render[c, py, px, lab_at + k]
        start = offsets[job]
        gcol = np.empty(K)
        col_g = np.empty(K)
        for jj in range(max_last - 1, -1, -1):
            j = start + jj
            g = ids[j]
            bx0 = max(boxes[c, g, 0], px0)
            bx1 = min(boxes[c, g, 1], px1)
            by0 = max(boxes[c, g, 2], py0)
            by1 = min(boxes[c, g, 3], py1)
            mx = np.float64(means2d[c, g, 0])
            my = np.float64(means2d[c, g, 1])
            ca = np.float64(conics[c, g, 0])
            cb = np.float64(conics[c, g, 1])
            cc = np.float64(conics[c, g, 2])
            o = np.float64(opac[c, g])
            lg = labels[g]
            q0 = pair_px[j] - by0 * (bx1 - bx0) - bx0
            gmx = 0.0
            gmy = 0.0
            ga = 0.0
            gb = 0.0
            gc = 0.0
            go = 0.0
            for k in range(K):
                gcol[k] = 0.0
                col_g[k] = colors[c, g, k]
            for py in range(by0, by1):
                dy = my - (py + 0.5)
                row = (py - py0) * tw - px0
                qrow = q0 + py * (bx1 - bx0)
                for px in range(bx0, bx1):
                    p = row + px
                    if jj >= lst[p]:
                        continue
                    # the forward's exp(-sigma) where this Gaussian contributed to the pixel, else -1: the
                    # pixels and floats of recomputing sigma, its bounds and the 1/255 test, without the exp
                    vis = vis_px[qrow + px]
                    if vis < 0.0:
                        continue
                    dx = mx - (px + 0.5)
                    alpha = min(ALPHA_MAX, o * vis)
                    ra = 1.0 / (1.0 - alpha)
                    tp = trans[p] * ra  # transmittance in front of this Gaussian
                    trans[p] = tp
                    fac = alpha * tp
                    v_a = tfin[p] * ra * va[p]  # d(1 - T_final)/d alpha
                    cv = 0.0  # sum_k colour_k x v_out_k of this Gaussian
                    for k in range(K):
                        gcol[k] += fac * vo[p, k]
                        cv += col_g[k] * vo[p, k]
                    if lg >= 0:
                        cv += vl[p, lg]
                    v_a += cv * tp - behind[p] * ra
                    behind[p] += cv * fac
                    if o * vis <= ALPHA_MAX:
                        v_sigma = -o * vis * v_a
                        gmx += v_sigma * (ca * dx + cb * dy)
                        gmy += v_sigma * (cb * dx + cc * dy)
                        ga += 0.5 * v_sigma * dx * dx
                        gb += v_sigma * dx * dy
                        gc += 0.5 * v_sigma * dy * dy
                        go += vis * v_a
            g_pairs[j, 0] = gmx
            g_pairs[j, 1] = gmy
            g_pairs[j, 2] = ga
            g_pairs[j, 3] = gb
            g_pairs[j, 4] = gc
            g_pairs[j, 5] = go
            for k in range(K):
                g_pairs[j, 6 + k] = gcol[k]


@nb.njit(parallel=True, cache=True, fastmath=True, error_model="numpy")
def _reduce_pairs(g_pairs, offsets, ids, n_cams, n_gauss):  # pragma: no cover - numba
    per_cam = (offsets.shape[0] - 1) // n_cams
    out = np.zeros((n_cams, n_gauss, g_pairs.shape[1]))
    for c in nb.prange(n_cams):
        for j in range(offsets[c * per_cam], offsets[(c + 1) * per_cam]):
            g = ids[j]
            for q in range(g_pairs.shape[1]):
                out[c, g, q] += g_pairs[j, q]
    return out


def _np(x: Tensor) -> np.ndarray:
    return x.detach().contiguous().numpy()


class _RasterizeToPixels(torch.autograd.Function):
    """Compositing of projected Gaussians; gradients to means2d, conics, opacities and colors."""

    @staticmethod
    def forward(ctx, means2d, conics, opacities, colors, labels, n_labels, lab_at, boxes, offsets, ids, width,
                height, tile_size, ntx, alpha_min, t_min):
        C, _, K = colors.shape
        # (the kernel writes every pixel of these)
        out = np.empty((C, height, width, K + n_labels), dtype=np.float64)
        t_final = np.empty((C, height, width), dtype=np.float64)
        last = np.empty((C, height, width), dtype=np.int32)
        args = (_np(means2d), _np(conics), _np(opacities), _np(colors), labels, boxes, offsets, ids)
        grad = any(ctx.needs_input_grad[:4])
        pair_px = _pair_pixels(boxes, offsets, ids, width, height, tile_size, ntx) if grad else np.zeros(1, np.int64)
        vis_px = np.empty(pair_px[-1] if grad else 0)  # (each pair's block set to -1 by the forward)
        gconst = _gauss_consts(args[1], args[2], boxes, alpha_min)
        _forward(*args, width, height, tile_size, ntx, alpha_min, t_min, lab_at, out, t_final, last, pair_px,
                 vis_px, gconst)
        ctx.args = args
        ctx.vis = (pair_px, vis_px)
        ctx.geom = (width, height, tile_size, ntx, alpha_min)
        ctx.t_final, ctx.last = t_final, last
        ctx.dtype = colors.dtype
        ctx.lab_at = lab_at
        render = torch.from_numpy(out).to(colors.dtype)
        alphas = torch.from_numpy(1.0 - t_final).to(colors.dtype)
        return render, alphas

    @staticmethod
    def backward(ctx, v_render, v_alphas):
        means2d, conics, opac, colors, labels, boxes, offsets, ids = ctx.args
        C, N, K = colors.shape
        v_all = np.ascontiguousarray(v_render.detach().double().numpy())
        v_alpha = np.ascontiguousarray(v_alphas.detach().double().numpy())
        g_pairs = np.zeros((ids.shape[0], 6 + K))
        width, height, tile_size, ntx, _ = ctx.geom
        _backward(means2d, conics, opac, colors, labels, boxes, offsets, ids, width, height, tile_size, ntx,
                  ctx.t_final, ctx.last, ctx.lab_at, v_all, v_alpha, g_pairs, *ctx.vis)
        grads = torch.from_numpy(_reduce_pairs(g_pairs, offsets, ids, C, N)).to(ctx.dtype)
        return (grads[..., 0:2], grads[..., 2:5], grads[..., 5], grads[..., 6:],
                None, None, None, None, None, None, None, None, None, None, None, None)


def rasterize_cpu(
    proj: Projection,
    colors: Tensor,
    width: int,
    height: int,
    tile_size: int = 16,
    truncate: bool = True,
    labels: Tensor | None = None,
    n_labels: int = 0,
    labels_at: int | None = None,
) -> tuple[Tensor, Tensor, dict]:
    """Composite projected Gaussians with the numba kernels (same contract as ``rasterize_pairs``).

    Args:
        proj: projected Gaussians (CPU tensors).
        colors: ``[C, N, K]`` per-camera features.
        width: image width W.
        height: image height H.
        tile_size: tile edge in pixels.
        truncate: False disables the 1/255 threshold and the early stop (exact gradient checks).
        labels: ``[N]`` int, -1 or a channel in ``[0, n_labels)``: the features
            ``one_hot(labels, n_labels)`` appended to ``colors`` without building them (a Gaussian
            composites into its own label channel only; no gradient to them).
        n_labels: the number of label channels.
        labels_at: the render channel the label channels start at (default K: after the features);
            the features from ``labels_at`` on follow them (no concatenation, in the render or its gradient).

    Returns:
        ``(render [C, H, W, K + n_labels], alphas [C, H, W, 1], info)`` without background; ``info``
        holds ``tile_offsets`` and ``n_isects`` (number of tile-Gaussian pairs).
    """
    if tile_size < 1:
        raise ValueError(f"tile_size must be >= 1, got {tile_size}")
    C = colors.shape[0]
    ntx = (width + tile_size - 1) // tile_size
    nty = (height + tile_size - 1) // tile_size
    radii = proj.radii.detach().numpy()
    boxes = _pixel_bboxes(_np(proj.means2d), radii, width, height)
    orders = _depth_orders(_np(proj.depths), radii)
    cam_start = np.zeros(C + 1, np.int64)
    cam_start[1:] = np.cumsum([len(o) for o in orders])
    order_flat = np.concatenate(orders).astype(np.int64) if C else np.zeros(0, np.int64)
    offsets, ids = _bin_tiles(order_flat, cam_start, boxes, tile_size, ntx, nty)
    alpha_min = ALPHA_MIN if truncate else 0.0
    t_min = T_MIN if truncate else 0.0
    N = colors.shape[1]
    lab = np.full(N, -1, np.int32) if labels is None else labels.detach().numpy().astype(np.int32)
    K = colors.shape[2]
    lab_at = K if labels_at is None else int(labels_at)
    if not 0 <= lab_at <= K:
        raise ValueError(f"labels_at must be in [0, {K}], got {labels_at}")
    render, alphas = _RasterizeToPixels.apply(
        proj.means2d, proj.conics, proj.opacities, colors, lab, int(n_labels) if labels is not None else 0,
        lab_at, boxes, offsets, ids, width, height, tile_size, ntx, alpha_min, t_min,
    )
    info = {"tile_offsets": offsets, "n_isects": int(ids.shape[0]), "tile_size": tile_size}
    return render, alphas[..., None], info


def warmup() -> None:
    """Compile (or load from the numba cache) the kernels for float32 and float64 on a tiny scene."""
    from dsg_env.splat._cpu_project import warmup as warmup_projection
    from dsg_env.splat._torch_ref import project_gaussians

    warmup_projection()
    for dtype in (torch.float32, torch.float64):
        means = torch.tensor([[0.0, 0.0, 2.0]], dtype=dtype, requires_grad=True)
        quats = torch.tensor([[1.0, 0.0, 0.0, 0.0]], dtype=dtype)
        scales = torch.full((1, 3), 0.1, dtype=dtype)
        opac = torch.tensor([0.8], dtype=dtype)
        view = torch.eye(4, dtype=dtype)[None]
        K = torch.tensor([[[8.0, 0, 4], [0, 8.0, 4], [0, 0, 1]]], dtype=dtype)
        proj = project_gaussians(means, quats, scales, opac, view, K, 8, 8)
        render, alphas, _ = rasterize_cpu(proj, torch.ones(1, 1, 3, dtype=dtype), 8, 8, tile_size=4)
        (render.sum() + alphas.sum()).backward()
