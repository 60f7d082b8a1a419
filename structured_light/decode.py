"""Gray-code (and phase-shift) decoding: camera images to projector coordinates per pixel.

Input: one camera's (N, H, W) uint8 or uint16 image stack, in the order of the
capture set's pattern list (white, black, Gray bits with or without inverses,
optional phase-shift frames). Output: a :class:`CameraDecode` with, per camera
pixel (row-major, flat index ``v * W + u``), the continuous projector column
``proj_x`` and row ``proj_y`` (projector pixels, pixel centres at integers), a
validity mask and the reason bits of every rejected pixel
(:data:`structured_light.cloud.INVALID_REASONS`).

Bit decisions (vectorised over the whole frame, one OpenCV pass per frame):

* with inverse frames: ``bit = pattern > inverse``; ``|pattern - inverse|`` below
  ``min_bit_contrast`` is an *uncertain* bit;
* without inverses: ``bit = pattern > (white + black) / 2``; uncertain when
  ``|pattern - (white + black) / 2|`` is below half that threshold;
* ``robust=True`` (Xu and Aliaga 2007; Moreno and Taubin 2012): direct and global
  light per pixel from the high-frequency frames, ``Ld = (Lmax - Lmin) / (1 - b)``,
  ``Lg = 2 (Lmin - b Lmax) / (1 - b^2)``; ``Ld < m`` is uncertain; where
  ``Ld > Lg`` the bit is ``pattern > inverse``; otherwise the bit is 0 if
  ``pattern <= Ld and inverse >= Lg``, 1 if ``pattern >= Lg and inverse <= Ld``,
  and uncertain otherwise.

An uncertain bit is still decided by its sign. At a stripe edge exactly one
Gray bit changes, so one uncertain bit per axis only chooses between two
adjacent projector pixels, which the sub-pixel step settles; a pixel with more
than ``max_uncertain_bits`` uncertain bits on an axis is rejected.

Thresholds are given for 8-bit images and scaled by 257 for 16-bit images (the
16-bit range is 257 times the 8-bit range).

Validity reasons (first that applies is the *primary* reason counted in the
statistics; all that apply are set in ``reasons``):

``shadow``            white - black below ``min_contrast``
``low_bit_contrast``  too many uncertain bits (or robust mode: direct light < m)
``saturated``         too many uncertain bits where the white frame is clipped
``code_outside``      decoded code outside ``[0, size)`` after the centring offset
``inconsistent``      integer code more than ``consistency_px`` from the median
                      of its 5x5 neighbourhood, or phase and Gray code disagree
``ray_gap``           set later by triangulation

Sub-pixel refinement (``subpixel=True``):

* phase-shift frames present for an axis: ``N``-step phase, unwrapped with the
  Gray code; its systematic error (projector gamma, aliased harmonics) is
  learnt per wrapped phase against the stripe-edge coordinate and removed, then
  it is averaged with the stripe-edge coordinate (``phase_weight``); pixels whose
  phase frames clip keep the edge coordinate;
* otherwise *stripe edges*: along camera rows (columns code) or camera columns
  (rows code), wherever the integer code steps by one between two neighbouring
  pixels, the one Gray bit that changes there is located at sub-pixel precision
  from the raw grey levels (zero crossing of ``pattern - inverse``, linearly
  interpolated); the projector coordinate of that edge is exactly ``c + 0.5``.
  Each pixel between two such edges gets the linear interpolation of their
  projector coordinates, so a flat plate is a plane and not a staircase. Pixels
  without edges on both sides keep the integer code.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from structured_light.capture import CaptureSet
from structured_light.checks import check_image_stack
from structured_light.cloud import INVALID_REASONS, DecodedCloud
from structured_light.patterns import Pattern, code_offset, gray_encode, n_bits

log = logging.getLogger(__name__)

#: Bit flag of each invalid reason in ``CameraDecode.reasons``.
REASON_BIT = {name: np.uint8(1 << i) for i, name in enumerate(INVALID_REASONS)}


@dataclass(frozen=True)
class CameraDecode:
    """Decoded projector coordinates of one camera.

    Attributes:
        proj_x: (H, W) float32 continuous projector column, projector px (pixel
            centres at integers); NaN where not valid.
        proj_y: (H, W) float32 continuous projector row; NaN where not valid or
            the capture has no row code.
        valid: (H, W) bool, pixel decoded.
        reasons: (H, W) uint8 bit flags ``1 << INVALID_REASONS.index(name)``.
        primary: (H, W) int8 index of the first reason in ``INVALID_REASONS``
            order, -1 where valid.
        code_x: (H, W) int32 integer projector column (-1 where not decoded).
        code_y: (H, W) int32 integer projector row (-1 where not decoded / absent).
        refined: (H, W) uint8 per pixel: bit 0 = x refined, bit 1 = y refined.
        white: (H, W) float32 white-frame grey level in [0, 1].
        contrast: (H, W) float32 (white - black) in [0, 1] of full scale.
        proj_size: (width, height) of the projector, px.
        stats: Counts and timings (seconds).
    """

    proj_x: np.ndarray
    proj_y: np.ndarray
    valid: np.ndarray
    reasons: np.ndarray
    primary: np.ndarray
    code_x: np.ndarray
    code_y: np.ndarray
    refined: np.ndarray
    white: np.ndarray
    contrast: np.ndarray
    proj_size: tuple[int, int]
    stats: dict = field(default_factory=dict)

    @property
    def image_size(self) -> tuple[int, int]:
        h, w = self.valid.shape
        return int(w), int(h)


@dataclass(frozen=True)
class PatternIndex:
    """Positions of the frames of a pattern sequence in the image stack.

    Attributes:
        white, black: Index of the full-on and full-off frames.
        gray: ``{axis: (positive, inverse)}`` index lists, MSB first; inverse
            entries are -1 when the set has no inverses.
        phase: ``{axis: (indices, steps, period_px)}`` for phase-shift frames.
    """

    white: int
    black: int
    gray: dict
    phase: dict


def index_patterns(patterns: Sequence[Pattern], proj_size: tuple[int, int]) -> PatternIndex:
    """Locate white, black, Gray and phase frames in a pattern list.

    Raises:
        ValueError: no white or black frame, a Gray axis with missing bits, a
            mixture of axes with and without inverses, or inconsistent phase frames.
    """
    white = black = -1
    gray: dict[str, dict[tuple[int, bool], int]] = {}
    phase: dict[str, list[tuple[int, Pattern]]] = {}
    for i, p in enumerate(patterns):
        if p.kind == "white" and white < 0:
            white = i
        elif p.kind == "black" and black < 0:
            black = i
        elif p.kind == "gray":
            gray.setdefault(p.axis, {})[(p.bit, bool(p.inverse))] = i
        elif p.kind == "phase":
            phase.setdefault(p.axis, []).append((i, p))
    if white < 0 or black < 0:
        raise ValueError(f"the pattern list needs a white and a black frame, got kinds {[p.kind for p in patterns]}")
    if "x" not in gray:
        raise ValueError("the pattern list has no Gray-code column patterns (axis 'x'); cannot decode")
    gray_idx = {}
    inv_flags = set()
    for axis, d in gray.items():
        size = proj_size[0] if axis == "x" else proj_size[1]
        nb = n_bits(size)
        pos = [d.get((b, False), -1) for b in range(nb)]
        if min(pos) < 0:
            missing = [b for b in range(nb) if pos[b] < 0]
            raise ValueError(
                f"Gray-code axis {axis!r} of a {size}-px projector needs bits 0..{nb - 1}, missing {missing}"
            )
        neg = [d.get((b, True), -1) for b in range(nb)]
        has_inv = min(neg) >= 0
        if not has_inv and max(neg) >= 0:
            raise ValueError(f"Gray-code axis {axis!r} has inverse frames for only some bits")
        inv_flags.add(has_inv)
        gray_idx[axis] = (pos, neg)
    phase_idx = {}
    for axis, lst in phase.items():
        steps = {p.steps for _, p in lst}
        periods = {p.period_px for _, p in lst}
        if len(steps) != 1 or len(periods) != 1:
            raise ValueError(f"phase frames of axis {axis!r} mix step counts or periods: {steps}, {periods}")
        n = steps.pop()
        by_step = {p.step: i for i, p in lst}
        if sorted(by_step) != list(range(n)):
            raise ValueError(f"phase frames of axis {axis!r} need steps 0..{n - 1}, got {sorted(by_step)}")
        phase_idx[axis] = ([by_step[k] for k in range(n)], n, float(periods.pop()))
    return PatternIndex(white=white, black=black, gray=gray_idx, phase=phase_idx)


def _transition_bit_table(size: int) -> np.ndarray:
    """(size - 1,) int16: index (0 = MSB) of the Gray bit that changes between columns c and c + 1."""
    nb = n_bits(size)
    c = np.arange(size - 1, dtype=np.int64) + code_offset(size)
    diff = gray_encode(c) ^ gray_encode(c + 1)
    pos = np.log2(np.maximum(diff, 1)).astype(np.int64)
    return (nb - 1 - pos).astype(np.int16)


def _robust_bit(
    P: np.ndarray, Iv: np.ndarray, g: np.ndarray, ld_lg: tuple[np.ndarray, np.ndarray], thr: float
) -> tuple[np.ndarray, np.ndarray]:
    """Moreno-Taubin robust bit classification; returns (bit mask 0/255, uncertain mask 0/255)."""
    Ld, Lg = ld_lg
    p = P.astype(np.float32)
    q = Iv.astype(np.float32)
    direct_wins = Ld > Lg
    simple_ok = direct_wins & (np.abs(p - q) >= thr)
    zero = (p <= Ld) & (q >= Lg)
    one = (p >= Lg) & (q <= Ld)
    bit = np.where(direct_wins, g > 0, one)
    certain = simple_ok | (~direct_wins & (zero | one))
    return (bit.astype(np.uint8) * 255), ((~certain).astype(np.uint8) * 255)


def _stripe_edges_subpixel(
    code: np.ndarray,
    ok: np.ndarray,
    stack: np.ndarray,
    pos: list[int],
    neg: list[int],
    thr_img: np.ndarray | None,
    size: int,
    axis: int,
    max_span_px: float = 16.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Refine integer codes by interpolating between located stripe edges.

    Edges are numbered line by line (a line is an image row for ``axis=1``, an
    image column for ``axis=0``), so the pixels between edge ``i`` and edge
    ``i + 1`` of the same line form one interval on which the projector
    coordinate is ``alpha_i + beta_i * s`` (``s`` the pixel position along the
    line). A running maximum of edge numbers along each line tells every pixel
    its interval; intervals whose edges are not one projector pixel apart or
    more than ``max_span_px`` apart are not used. Pixels with one usable edge
    only are extrapolated with the spacing of the two nearest edges on that side.

    Args:
        code: (H, W) int32 integer projector coordinate.
        ok: (H, W) bool pixels with a usable code.
        stack: The image stack (for the raw grey levels at edges).
        pos, neg: Gray frame indices (MSB first); ``neg`` -1 without inverses.
        thr_img: (white + black) / 2 when there are no inverses.
        size: Projector size along this code's axis.
        axis: Image axis along which to look for edges (1 = along rows, 0 = along columns).
        max_span_px: Longest camera distance between two edges used for interpolation.

    Returns:
        ``(value, refined)``: (H, W) float32 refined coordinate (integer code where
        not refined) and (H, W) bool refined mask.
    """
    H, W = code.shape
    if axis == 1:
        dC = code[:, 1:] - code[:, :-1]
        pair = ok[:, 1:] & ok[:, :-1] & ((dC == 1) | (dC == -1))
        line, s0 = np.nonzero(pair)  # sorted by row, then column
        f0 = line * W + s0
        f1 = f0 + 1
    else:
        dC = code[1:, :] - code[:-1, :]
        pair = ok[1:, :] & ok[:-1, :] & ((dC == 1) | (dC == -1))
        line, s0 = np.nonzero(pair.T)  # sorted by column, then row
        f0 = s0 * W + line
        f1 = f0 + W
    del dC, pair
    value = code.astype(np.float32)
    refined = np.zeros((H, W), bool)
    n_e = line.size
    if n_e < 2:
        return value, refined
    cflat = code.reshape(-1)
    c0 = cflat[f0]
    lo = np.minimum(c0, cflat[f1])
    tbit = _transition_bit_table(size)[lo]
    flat = stack.reshape(stack.shape[0], -1)
    pos_a = np.asarray(pos, np.int64)[tbit]
    a0 = flat[pos_a, f0].astype(np.float32)
    a1 = flat[pos_a, f1].astype(np.float32)
    if neg[0] >= 0:
        neg_a = np.asarray(neg, np.int64)[tbit]
        a0 -= flat[neg_a, f0]
        a1 -= flat[neg_a, f1]
    else:
        tf = thr_img.reshape(-1)
        a0 -= tf[f0]
        a1 -= tf[f1]
    den = a0 - a1
    den[den == 0] = 1.0
    t = a0 / den
    np.clip(t, 0.0, 1.0, out=t)
    e_pos = s0 + t  # edge position along its line, px (float64)
    e_val = lo + 0.5  # projector coordinate of the edge
    # intervals between consecutive edges of a line
    dv = e_val[1:] - e_val[:-1]
    span = e_pos[1:] - e_pos[:-1]
    iv_ok = (line[1:] == line[:-1]) & (np.abs(dv) == 1.0) & (span > 0) & (span <= max_span_px)
    beta = np.where(iv_ok, dv / np.where(iv_ok, span, 1.0), np.nan)
    alpha = e_val[:-1] - beta * e_pos[:-1]
    mid = np.where(iv_ok, np.minimum(e_val[:-1], e_val[1:]) + 0.5, -2).astype(np.int32)
    # sentinel interval n_e - 1 (after the last edge) and -1 (before the first)
    alpha = np.append(alpha, np.nan).astype(np.float32)
    beta = np.append(beta, np.nan).astype(np.float32)
    mid = np.append(mid, np.int32(-2))
    A = np.full((H, W), -1, np.int32)
    if axis == 1:
        A.reshape(-1)[f1] = np.arange(n_e, dtype=np.int32)
        prev = np.maximum.accumulate(A, axis=1)
        s_coord = np.arange(W, dtype=np.float32)[None, :]
    else:
        A.reshape(-1)[f1] = np.arange(n_e, dtype=np.int32)
        prev = A  # running maximum down the columns, row by row (faster than accumulate(axis=0))
        for r in range(1, H):
            np.maximum(prev[r - 1], prev[r], out=prev[r])
        s_coord = np.arange(H, dtype=np.float32)[:, None]
    # prev == -1 reads the sentinel at the end (index -1) of alpha/beta/mid
    good = (mid[prev] == code) & ok
    interp = alpha[prev] + beta[prev] * s_coord
    out = np.where(good, interp, value)
    refined |= good
    # one usable edge only: extrapolate with the spacing of the two edges on that side
    rest = np.flatnonzero((ok & ~good).reshape(-1))
    if rest.size:
        pe = prev.reshape(-1)[rest].astype(np.int64)
        if axis == 1:
            pl, ps = rest // W, (rest % W).astype(np.float64)
        else:
            pl, ps = rest % W, (rest // W).astype(np.float64)
        cr = cflat[rest].astype(np.float64)
        vflat = out.reshape(-1)
        rflat = refined.reshape(-1)
        done = np.zeros(rest.size, bool)
        for e1, e2 in ((pe, pe - 1), (pe + 1, pe + 2)):
            inb = (e1 >= 0) & (e1 < n_e) & (e2 >= 0) & (e2 < n_e) & ~done
            j = np.flatnonzero(inb)
            a, b = e1[j], e2[j]
            okk = (line[a] == pl[j]) & (line[b] == pl[j]) & (np.abs(e_val[a] - cr[j]) == 0.5)
            okk &= np.abs(e_val[a] - e_val[b]) == 1.0
            sp = np.abs(e_pos[a] - e_pos[b])
            dist = np.abs(ps[j] - e_pos[a])
            okk &= (sp > 0) & (sp <= max_span_px) & (dist <= 2.0 * sp)
            j, a, b, sp, dist = j[okk], a[okk], b[okk], sp[okk], dist[okk]
            ext = e_val[a] + (e_val[a] - e_val[b]) * dist / sp
            vflat[rest[j]] = np.clip(ext, cr[j] - 0.5, cr[j] + 0.5)
            rflat[rest[j]] = True
            done[j] = True
    return out, refined


def estimate_phase_gamma(samples: np.ndarray, steps: int) -> float:
    """Projector gamma that makes normalised phase frames most sinusoidal.

    Args:
        samples: (M, steps) normalised intensities ``(I_k - black) / (white - black)``
            in [0, 1] of pixels with good contrast.
        steps: Number of phase steps (>= 4; with 3 steps every gamma fits, 1.0 is returned).

    Returns:
        The gamma in [1, 3.5] minimising the residual of a least-squares
        ``a + b cos(delta_k) + c sin(delta_k)`` fit to ``samples ** (1 / gamma)``.
    """
    if steps < 4 or len(samples) < 100:
        return 1.0
    d = 2 * np.pi * np.arange(steps) / steps
    A = np.stack([np.ones(steps), np.cos(d), np.sin(d)], axis=1)
    Pm = np.eye(steps) - A @ np.linalg.pinv(A)  # residual projector
    s = np.clip(samples.astype(np.float64), 1e-6, 1.0)

    def cost(gamma: float) -> float:
        y = s ** (1.0 / gamma)
        r = y @ Pm.T
        amp = np.abs(y @ np.linalg.pinv(A).T[:, 1:]).sum(axis=1)
        return float((r**2).sum() / max((amp**2).sum(), 1e-12))

    grid = np.arange(1.0, 3.51, 0.1)
    costs = [cost(g) for g in grid]
    g0 = float(grid[int(np.argmin(costs))])
    fine = np.arange(max(1.0, g0 - 0.1), min(3.5, g0 + 0.1) + 1e-9, 0.01)
    return float(fine[int(np.argmin([cost(g) for g in fine]))])


def _phase_refine(
    stack: np.ndarray,
    idx: list[int],
    steps: int,
    period: float,
    white: np.ndarray,
    black: np.ndarray,
    coarse: np.ndarray,
    ok: np.ndarray,
    vmax: int,
    gamma: float | None,
    min_contrast: float,
    edge_ref: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Phase-shift coordinate on pixels ``ok``; returns (value, phase_ok, disagree, gamma)."""
    pix = np.flatnonzero(ok)
    flat = stack.reshape(stack.shape[0], -1)
    w = white.reshape(-1)[pix].astype(np.float32)
    b = black.reshape(-1)[pix].astype(np.float32)
    inv_c = 1.0 / np.maximum(w - b, 1.0)
    frames = np.empty((steps, pix.size), np.float32)
    clipped = np.zeros(pix.size, bool)
    for k, i in enumerate(idx):
        raw = flat[i, pix]
        clipped |= raw >= vmax
        frames[k] = (raw.astype(np.float32) - b) * inv_c
    np.clip(frames, 0.0, 1.0, out=frames)
    if gamma is None:
        good = (~clipped) & ((w - b) > 3 * min_contrast)
        sel = np.flatnonzero(good)
        if sel.size > 20000:
            sel = sel[:: sel.size // 20000]
        gamma = estimate_phase_gamma(frames[:, sel].T, steps)
    if gamma != 1.0:
        np.power(frames, np.float32(1.0 / gamma), out=frames)
    d = 2 * np.pi * np.arange(steps) / steps
    S = np.tensordot(np.sin(d).astype(np.float32), frames, axes=1)
    C = np.tensordot(np.cos(d).astype(np.float32), frames, axes=1)
    phi = np.arctan2(S, C)  # = 2 pi x / period (mod 2 pi)
    xw = (phi * np.float32(period / (2 * np.pi))) % np.float32(period)
    cval = coarse.reshape(-1)[pix]
    x = xw + np.float32(period) * np.round((cval - xw) / np.float32(period))
    amp = np.sqrt(S * S + C * C) * np.float32(2.0 / steps)
    phase_ok = (~clipped) & (amp > 0.05)
    if edge_ref is not None:
        # systematic phase error (projector gamma left-overs, defocus of the
        # distorted fringe, harmonics aliased by N steps) is a function of the
        # wrapped phase: learn it against the unbiased stripe-edge coordinate
        nb = 128
        b_idx = np.minimum((xw * np.float32(nb / period)).astype(np.int32), nb - 1)
        diff = x - cval
        learn = phase_ok & edge_ref.reshape(-1)[pix] & (np.abs(diff) < 0.5)
        if learn.sum() > 50 * nb:
            cnt = np.bincount(b_idx[learn], minlength=nb)
            corr = np.bincount(b_idx[learn], weights=diff[learn], minlength=nb) / np.maximum(cnt, 1)
            x = x - corr.astype(np.float32)[b_idx]
    out = np.full(coarse.size, np.nan, np.float32)
    out[pix] = x
    pok = np.zeros(coarse.size, bool)
    pok[pix] = phase_ok
    dis = np.zeros(coarse.size, bool)
    dis[pix] = phase_ok & (np.abs(x - cval) > 1.0)
    shape = coarse.shape
    return out.reshape(shape), pok.reshape(shape), dis.reshape(shape), float(gamma)


def decode_camera(
    images: np.ndarray,
    patterns: Sequence[Pattern],
    proj_size: tuple[int, int],
    *,
    bit_depth: int | None = None,
    min_contrast_8bit: float = 20.0,
    min_bit_contrast_8bit: float = 4.0,
    max_uncertain_bits: int = 1,
    robust: bool = False,
    robust_b: float = 0.5,
    robust_min_direct_8bit: float = 5.0,
    robust_levels: int = 3,
    subpixel: bool = True,
    consistency_px: float = 2.0,
    phase_gamma: float | None = 1.0,
    phase_weight: float = 0.2,
) -> CameraDecode:
    """Decode one camera's image stack to projector coordinates.

    Args:
        images: (N, H, W) uint8 or uint16 stack, one image per entry of ``patterns``.
        patterns: The pattern descriptors in capture order.
        proj_size: (width, height) of the projector, px.
        bit_depth: 8 or 16; default from the dtype.
        min_contrast_8bit: White - black below this (8-bit DN) is ``shadow``.
        min_bit_contrast_8bit: ``|pattern - inverse|`` below this (8-bit DN) is an
            uncertain bit (half of it against ``(white + black) / 2``).
        max_uncertain_bits: Uncertain bits tolerated per axis (see module doc).
        robust: Use the direct/global robust bit classification.
        robust_b: Projector black ratio ``b`` of the direct/global separation.
        robust_min_direct_8bit: ``m``: direct light below this is uncertain.
        robust_levels: Number of the finest Gray levels used to estimate
            ``Lmax``/``Lmin`` (both axes, both polarities).
        subpixel: Refine integer codes (phase shift or stripe edges).
        consistency_px: Reject integer codes further than this (projector px)
            from their 5x5 median.
        phase_gamma: Projector gamma for linearising phase frames; 1.0 = no
            linearisation (default: the phase error left by gamma is learnt per
            wrapped phase against the stripe edges instead, which is less noisy
            than ``n ** (1 / gamma)`` in the dark half of the fringe); None =
            estimate the gamma from the frames (:func:`estimate_phase_gamma`).
        phase_weight: Weight of the phase coordinate where the stripe-edge
            coordinate also exists (inverse-variance weight measured on the
            virtual rig: edges about 0.03 px, 4-step phase about 0.06 px RMS);
            pixels without edge refinement take the phase coordinate alone.

    Returns:
        The :class:`CameraDecode`.

    Raises:
        ValueError: wrong stack shape or dtype, a stack that does not match the
            pattern list, or a pattern list that cannot be decoded.
    """
    t0 = time.perf_counter()
    stack = check_image_stack(images, name="images")
    if len(patterns) != stack.shape[0]:
        raise ValueError(f"images has {stack.shape[0]} frames but the pattern list has {len(patterns)} entries")
    bd = bit_depth if bit_depth is not None else (16 if stack.dtype == np.uint16 else 8)
    if bd not in (8, 16):
        raise ValueError(f"bit_depth must be 8 or 16, got {bd}")
    if (bd == 16) != (stack.dtype == np.uint16):
        raise ValueError(f"bit_depth {bd} does not match the image dtype {stack.dtype}")
    pw, ph = int(proj_size[0]), int(proj_size[1])
    if pw < 2 or ph < 2:
        raise ValueError(f"proj_size must be at least 2x2, got {proj_size}")
    scale = 257.0 if bd == 16 else 1.0
    vmax = 65535 if bd == 16 else 255
    idx = index_patterns(patterns, (pw, ph))
    H, W = stack.shape[1:]
    white = stack[idx.white]
    black = stack[idx.black]
    min_c = float(min_contrast_8bit) * scale
    min_b = float(min_bit_contrast_8bit) * scale
    contrast_raw = cv2.subtract(white, black)  # saturating at 0
    shadow = cv2.compare(contrast_raw, min_c, cv2.CMP_LT) > 0
    white_clip = white >= vmax
    has_inv = idx.gray["x"][1][0] >= 0
    thr_img = None if has_inv else cv2.addWeighted(white, 0.5, black, 0.5, 0.0)

    robust_ld_lg = None
    low_direct = np.zeros((H, W), bool)
    if robust:
        frames = []
        for pos, neg in idx.gray.values():
            for k in range(max(0, len(pos) - robust_levels), len(pos)):
                frames.append(pos[k])
                if neg[k] >= 0:
                    frames.append(neg[k])
        lmax = stack[frames[0]].copy()
        lmin = stack[frames[0]].copy()
        for i in frames[1:]:
            cv2.max(lmax, stack[i], dst=lmax)
            cv2.min(lmin, stack[i], dst=lmin)
        b = float(robust_b)
        if not 0.0 <= b < 1.0:
            raise ValueError(f"robust_b must be in [0, 1), got {robust_b}")
        lmaxf = lmax.astype(np.float32)
        lminf = lmin.astype(np.float32)
        Ld = (lmaxf - lminf) / np.float32(1.0 - b)
        Lg = np.maximum(np.float32(2.0 / (1.0 - b * b)) * (lminf - np.float32(b) * lmaxf), 0.0)
        low_direct = Ld < np.float32(robust_min_direct_8bit * scale)
        robust_ld_lg = (Ld, Lg)

    reasons = np.zeros((H, W), np.uint8)
    reasons[shadow] |= REASON_BIT["shadow"]
    reasons[low_direct] |= REASON_BIT["low_bit_contrast"]
    codes = {}
    t_bits = time.perf_counter()
    for axis, (pos, neg) in idx.gray.items():
        size = pw if axis == "x" else ph
        code_u, n_unc = _decode_axis_bits_counted(stack, pos, neg, thr_img, min_b, robust_ld_lg)
        code = code_u.astype(np.int32)
        code -= code_offset(size)
        too_unc = n_unc > max_uncertain_bits
        reasons[too_unc & ~white_clip] |= REASON_BIT["low_bit_contrast"]
        reasons[too_unc & white_clip] |= REASON_BIT["saturated"]
        outside = (code < 0) | (code >= size)
        reasons[outside] |= REASON_BIT["code_outside"]
        codes[axis] = code
    t_bits = time.perf_counter() - t_bits

    # decode consistency: integer code against its 5x5 median
    base_ok = reasons == 0
    if consistency_px > 0:
        for code in codes.values():
            c16 = np.where(base_ok, code + 1, 0).astype(np.uint16)
            med = cv2.medianBlur(c16, 5).astype(np.int32) - 1
            bad = base_ok & (np.abs(code - med) > consistency_px)
            reasons[bad] |= REASON_BIT["inconsistent"]
    ok = reasons == 0

    t_sub = time.perf_counter()
    values = {}
    refined_any = np.zeros((H, W), np.uint8)
    gammas = {}
    for ai, (axis, code) in enumerate(codes.items()):
        size = pw if axis == "x" else ph
        pos, neg = idx.gray[axis]
        if subpixel:
            val, ref = _stripe_edges_subpixel(
                code, ok, stack, pos, neg, thr_img, size, axis=1 if axis == "x" else 0
            )
        else:
            val, ref = code.astype(np.float32), np.zeros((H, W), bool)
        if subpixel and axis in idx.phase:
            pidx, steps, period = idx.phase[axis]
            pval, pok, dis, gam = _phase_refine(
                stack, pidx, steps, period, white, black, val, ok, vmax, phase_gamma, min_c, edge_ref=ref
            )
            gammas[axis] = gam
            use = pok & ~dis
            fused = np.where(ref, (1.0 - phase_weight) * val + phase_weight * pval, pval)
            val = np.where(use, fused, val)
            ref = ref | use
            reasons[dis] |= REASON_BIT["inconsistent"]
        values[axis] = val
        refined_any |= (ref.astype(np.uint8) << ai).astype(np.uint8)
    t_sub = time.perf_counter() - t_sub

    valid = reasons == 0
    primary = np.full((H, W), -1, np.int8)
    for i in range(len(INVALID_REASONS) - 1, -1, -1):
        primary[(reasons & np.uint8(1 << i)) > 0] = i
    px = np.where(valid, values["x"], np.nan).astype(np.float32)
    py = (
        np.where(valid, values["y"], np.nan).astype(np.float32)
        if "y" in values
        else np.full((H, W), np.nan, np.float32)
    )
    cx = np.where(valid | ~shadow, codes["x"], -1).astype(np.int32)
    cy = np.where(valid | ~shadow, codes["y"], -1).astype(np.int32) if "y" in codes else np.full((H, W), -1, np.int32)
    inv_full = 1.0 / float(vmax)
    stats = {
        "pixels": int(H * W),
        "valid": int(valid.sum()),
        "primary_reason_counts": {
            name: int((primary == i).sum()) for i, name in enumerate(INVALID_REASONS)
        },
        "white_clipped": int(white_clip.sum()),
        "refined_x": int((refined_any & 1).astype(bool)[valid].sum()),
        "refined_y": int((refined_any & 2).astype(bool)[valid].sum()),
        "phase_gamma": gammas,
        "time_bits_s": t_bits,
        "time_subpixel_s": t_sub,
        "time_s": time.perf_counter() - t0,
    }
    log.debug("decoded %dx%d: %d valid (%.1f%%)", W, H, stats["valid"], 100.0 * stats["valid"] / (H * W))
    return CameraDecode(
        proj_x=px,
        proj_y=py,
        valid=valid,
        reasons=reasons,
        primary=primary,
        code_x=cx,
        code_y=cy,
        refined=refined_any,
        white=(white.astype(np.float32) * np.float32(inv_full)),
        contrast=(contrast_raw.astype(np.float32) * np.float32(inv_full)),
        proj_size=(pw, ph),
        stats=stats,
    )


def _decode_axis_bits_counted(
    stack: np.ndarray,
    pos: list[int],
    neg: list[int],
    thr_img: np.ndarray | None,
    min_bit: float,
    robust_ld_lg: tuple[np.ndarray, np.ndarray] | None,
) -> tuple[np.ndarray, np.ndarray]:
    """Binary code (uint16, with the centring offset still in) and uncertain-bit count (uint8).

    One pass per Gray level over the whole frame with OpenCV: compare, absolute
    difference, threshold, Gray-to-binary by running XOR, shift into the code.
    """
    H, W = stack.shape[1:]
    code = np.zeros((H, W), np.uint16)
    n_unc = np.zeros((H, W), np.uint8)
    prev = np.zeros((H, W), np.uint8)
    has_inv = neg[0] >= 0
    thr_val = float(min_bit if has_inv else min_bit / 2.0)
    for k in range(len(pos)):
        P = stack[pos[k]]
        Iv = stack[neg[k]] if has_inv else thr_img
        g = cv2.compare(P, Iv, cv2.CMP_GT)  # 255 where the Gray bit is 1
        if robust_ld_lg is None:
            unc = cv2.compare(cv2.absdiff(P, Iv), thr_val, cv2.CMP_LT)
        else:
            g, unc = _robust_bit(P, Iv, g, robust_ld_lg, thr_val)
        np.add(n_unc, unc >> 7, out=n_unc)  # 255 >> 7 == 1
        b = cv2.bitwise_xor(prev, g)  # binary bit = previous binary bit XOR Gray bit
        np.left_shift(code, 1, out=code)
        np.bitwise_or(code, b >> 7, out=code, casting="unsafe")
        prev = b
    return code, n_unc


METHODS = ("projector", "stereo", "both")


def check_capture_for_decoding(capture: CaptureSet, *, min_contrast_8bit: float = 20.0) -> None:
    """Validate a capture set before decoding.

    Raises:
        ValueError: camera stacks of different shapes, stacks that do not match
            the pattern list or the calibration, or an all-dark capture (no pixel
            with white - black above the shadow threshold in either camera).
    """
    if len(capture.images) != 2:
        raise ValueError(f"a capture set needs two camera stacks, got {len(capture.images)}")
    s0 = check_image_stack(capture.images[0], name="cam0 images")
    s1 = check_image_stack(capture.images[1], name="cam1 images")
    if s0.shape != s1.shape or s0.dtype != s1.dtype:
        raise ValueError(f"cam0 images are {s0.shape} {s0.dtype} but cam1 images are {s1.shape} {s1.dtype}")
    if s0.shape[0] != len(capture.patterns):
        raise ValueError(f"the capture has {s0.shape[0]} images per camera but {len(capture.patterns)} patterns")
    cal = capture.calibration
    h, w = s0.shape[1:]
    for cam in cal.cameras:
        if (cam.width, cam.height) != (w, h):
            raise ValueError(f"images are {w}x{h} but the calibration of {cam.name} is {cam.width}x{cam.height}")
    idx = index_patterns(capture.patterns, (cal.projector.width, cal.projector.height))
    scale = 257.0 if s0.dtype == np.uint16 else 1.0
    lit = 0
    for s in (s0, s1):
        c = cv2.subtract(s[idx.white], s[idx.black])
        lit += int(cv2.countNonZero(cv2.compare(c, float(min_contrast_8bit) * scale, cv2.CMP_GE)))
    if lit < 0.0005 * 2 * w * h:
        vmax = max(int(s0[idx.white].max()), int(s1[idx.white].max()))
        raise ValueError(
            f"the capture is all dark: {lit} of {2 * w * h} pixels have white - black >= "
            f"{min_contrast_8bit:g} (8-bit DN); brightest white-frame pixel {vmax}"
        )


def _fuse_weight(kappa: float) -> float:
    """Weight of the projector depth in the fused depth, given stereo/projector sensitivity ratio.

    Errors: projector ``A e0``, stereo ``B (e0 - e1)`` with independent code
    errors e0, e1 of equal variance and ``B = kappa A``; the weight ``alpha`` of
    ``alpha z_p + (1 - alpha) z_s`` minimising the variance.
    """
    den = (1.0 - kappa) ** 2 + kappa**2
    if not np.isfinite(kappa) or den < 1e-12:
        return 1.0
    return float(np.clip(kappa * (2.0 * kappa - 1.0) / den, 0.0, 1.0))


def decode_capture(
    capture: CaptureSet,
    *,
    method: str = "both",
    robust: bool = False,
    min_contrast_8bit: float = 20.0,
    min_bit_contrast_8bit: float = 4.0,
    subpixel: bool = True,
    max_ray_gap_mm: float = 0.5,
    max_uncertain_bits: int = 1,
    consistency_px: float = 2.0,
    phase_gamma: float | None = 1.0,
    phase_weight: float = 0.2,
    robust_b: float = 0.5,
    robust_min_direct_8bit: float = 5.0,
    projector_mode: str = "plane",
    workers: int = 2,
    progress: Callable[[int], None] | None = None,
) -> DecodedCloud:
    """Decode a capture set and triangulate it into one organised cloud (base frame, mm).

    Args:
        capture: The capture set (both cameras).
        method: ``projector`` (each camera against the projector), ``stereo``
            (cam0 pixels matched to cam1 by equal projector codes, ray-ray
            midpoint) or ``both`` (each camera's projector depth fused with its
            stereo depth where a match exists; pixels whose two depths differ by
            more than ``max_ray_gap_mm`` are rejected as ``ray_gap``).
        robust: Direct/global robust bit classification (shiny metal).
        min_contrast_8bit: Shadow threshold on white - black, 8-bit DN.
        min_bit_contrast_8bit: Uncertain-bit threshold, 8-bit DN.
        subpixel: Sub-pixel refinement (phase shift or stripe edges).
        max_ray_gap_mm: Reject points whose rays miss by more than this, mm.
        max_uncertain_bits: Uncertain bits tolerated per axis.
        consistency_px: Median-consistency threshold, projector px.
        phase_gamma: Projector gamma of phase frames (1.0 = learn the phase
            error against the stripe edges, None = estimate the gamma).
        phase_weight: Weight of the phase coordinate against the stripe-edge one.
        robust_b: ``b`` of the direct/global separation.
        robust_min_direct_8bit: ``m`` of the robust classification, 8-bit DN.
        projector_mode: ``plane`` or ``ray`` camera-projector triangulation.
        workers: Threads for decoding the two cameras (1 or 2).
        progress: Called with 1 after each of the 4 steps (decode cam0, decode
            cam1, triangulate cam0, triangulate cam1).

    Returns:
        The :class:`DecodedCloud`: cam0 points first, then cam1, each in pixel
        order; ``stats`` holds per-camera valid fractions and primary-reason
        fractions (``reasons``), point counts and timings.

    Raises:
        ValueError: bad arguments or a capture set that cannot be decoded (see
            :func:`check_capture_for_decoding`).
    """
    from structured_light.triangulate import (
        match_codes,
        normalized_at,
        normalized_lut,
        ray_ray_midpoint,
        to_base,
        triangulate_projector_pixels,
    )

    if method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(METHODS)}, got {method!r}")
    if not max_ray_gap_mm > 0:
        raise ValueError(f"max_ray_gap_mm must be > 0, got {max_ray_gap_mm}")
    t0 = time.perf_counter()
    check_capture_for_decoding(capture, min_contrast_8bit=min_contrast_8bit)
    cal = capture.calibration
    proj = cal.projector
    cams = cal.cameras
    kw = dict(
        bit_depth=capture.bit_depth,
        min_contrast_8bit=min_contrast_8bit,
        min_bit_contrast_8bit=min_bit_contrast_8bit,
        max_uncertain_bits=max_uncertain_bits,
        robust=robust,
        robust_b=robust_b,
        robust_min_direct_8bit=robust_min_direct_8bit,
        subpixel=subpixel,
        consistency_px=consistency_px,
        phase_gamma=phase_gamma,
        phase_weight=phase_weight,
    )

    def _dec(i: int) -> CameraDecode:
        d = decode_camera(capture.images[i], capture.patterns, (proj.width, proj.height), **kw)
        if progress is not None:
            progress(1)
        return d

    if workers > 1:
        with ThreadPoolExecutor(max_workers=2) as ex:
            decs = list(ex.map(_dec, (0, 1)))
    else:
        decs = [_dec(0), _dec(1)]
    t_dec = time.perf_counter() - t0
    has_rows = all(np.isfinite(d.proj_y).any() for d in decs)
    if method in ("stereo", "both") and not has_rows:
        if method == "stereo":
            raise ValueError("stereo matching needs row codes (Gray axis 'y'); this capture has only columns")
        log.warning("no row codes: method 'both' falls back to 'projector'")
        method = "projector"

    t1 = time.perf_counter()
    W, H = capture.image_size

    def _tri(ci: int) -> dict:
        cam, other = cams[ci], cams[1 - ci]
        dec = decs[ci]
        out: dict = {}
        if method == "stereo" and ci == 1:
            return {"pix": np.zeros(0, np.int64), "pts": np.zeros((0, 3)), "gap": np.zeros(0)}
        lut = normalized_lut(cam).reshape(-1, 2)
        if method in ("projector", "both"):
            pix = np.flatnonzero(dec.valid.reshape(-1))
            xy_n = lut[pix].astype(np.float64)
            pxy = np.stack([dec.proj_x.reshape(-1)[pix], dec.proj_y.reshape(-1)[pix]], axis=1)
            pts_c, gap, sens = triangulate_projector_pixels(cam, proj, xy_n, pxy, mode=projector_mode)
            z_p = pts_c[:, 2]
        if method in ("stereo", "both"):
            pa, uv_b, _res = match_codes(dec, decs[1 - ci])
            xa_n = lut[pa].astype(np.float64)
            xb_n = normalized_at(other, uv_b)
            T_a_b = cam.T_dev_base @ other.T_base_dev
            da = np.concatenate([xa_n, np.ones((pa.size, 1))], axis=1)
            db = np.concatenate([xb_n, np.ones((pa.size, 1))], axis=1) @ T_a_b[:3, :3].T
            mid, gap_s, s_par, _ = ray_ray_midpoint(np.zeros(3), da, T_a_b[:3, 3], db)
        if method == "projector":
            keep = np.isfinite(z_p) & (z_p > 0) & (gap <= max_ray_gap_mm)
            out.update(pix=pix[keep], pts=pts_c[keep], gap=gap[keep], n_gap=int((~keep).sum()), rejected=pix[~keep])
        elif method == "stereo":
            keep = np.isfinite(gap_s) & (s_par > 0) & (gap_s <= max_ray_gap_mm)
            out.update(pix=pa[keep], pts=mid[keep], gap=gap_s[keep], n_gap=int((~keep).sum()), rejected=pa[~keep])
        else:
            # fuse along the camera ray: z = alpha z_p + (1 - alpha) z_s where matched
            pos = np.full(H * W, -1, np.int64)
            pos[pix] = np.arange(pix.size)
            j = pos[pa]
            okm = (j >= 0) & np.isfinite(gap_s) & (s_par > 0)
            j, pa_m, s_m, gs = j[okm], pa[okm], s_par[okm], gap_s[okm]
            kappa = np.nan
            if pa_m.size > 100:
                # stereo depth change for +1 projector column at camera A (sampled)
                sel = np.linspace(0, pa_m.size - 1, min(3000, pa_m.size)).astype(np.int64)
                dec_shift = _shifted_decode(dec, pa_m[sel], 1.0)
                pa2, uv2, _ = match_codes(dec_shift, decs[1 - ci])
                if pa2.size > 50:
                    xa2 = lut[pa2].astype(np.float64)
                    xb2 = normalized_at(other, uv2)
                    da2 = np.concatenate([xa2, np.ones((pa2.size, 1))], axis=1)
                    db2 = np.concatenate([xb2, np.ones((pa2.size, 1))], axis=1) @ T_a_b[:3, :3].T
                    _, _, s2, _ = ray_ray_midpoint(np.zeros(3), da2, T_a_b[:3, 3], db2)
                    base_s = np.full(H * W, np.nan)
                    base_s[pa_m] = s_m
                    sens_full = np.full(H * W, np.nan)
                    sens_full[pix] = sens
                    ratio = (s2 - base_s[pa2]) / sens_full[pa2]
                    ratio = ratio[np.isfinite(ratio)]
                    if ratio.size > 50:
                        kappa = float(np.median(ratio))
            alpha = _fuse_weight(kappa)
            z = z_p.copy()
            z_s = s_m  # d has z = 1, so the ray parameter is the depth
            disagree = np.abs(z_s - z_p[j]) > max_ray_gap_mm
            z[j] = np.where(disagree, np.nan, alpha * z_p[j] + (1.0 - alpha) * z_s)
            gap_f = gap.copy()
            gap_f[j] = np.maximum(gap[j], gs)
            keep = np.isfinite(z) & (z > 0) & (gap_f <= max_ray_gap_mm)
            pts_c = xy_n * z[:, None]
            pts_c = np.concatenate([pts_c, z[:, None]], axis=1)
            out.update(
                pix=pix[keep], pts=pts_c[keep], gap=gap_f[keep], n_gap=int((~keep).sum()), rejected=pix[~keep],
                alpha=alpha, kappa=kappa, n_stereo=int(j.size),
            )
        out["pts"] = to_base(cam, out["pts"])
        if progress is not None:
            progress(1)
        return out

    if workers > 1:
        with ThreadPoolExecutor(max_workers=2) as ex:
            tris = list(ex.map(_tri, (0, 1)))
    else:
        tris = [_tri(0), _tri(1)]
    t_tri = time.perf_counter() - t1

    pts_l, col_l, cam_l, pix_l, q_l = [], [], [], [], []
    stats: dict = {"method": method, "robust": bool(robust), "cameras": {}}
    vmax = 1.0
    for ci, (dec, tr) in enumerate(zip(decs, tris, strict=True)):
        pix = tr["pix"]
        white = dec.white.reshape(-1)[pix]
        col = np.repeat(np.clip(white / vmax, 0, 1)[:, None], 3, axis=1).astype(np.float32)
        q_c = np.clip(dec.contrast.reshape(-1)[pix] / (64.0 / 255.0), 0.0, 1.0)
        q_g = np.clip(1.0 - tr["gap"] / max_ray_gap_mm, 0.0, 1.0)
        ref = dec.refined.reshape(-1)[pix]
        q_s = np.where((ref & 1) > 0, 1.0, 0.5)
        pts_l.append(tr["pts"])
        col_l.append(col)
        cam_l.append(np.full(pix.size, ci, np.int8))
        pix_l.append(pix.astype(np.int64))
        q_l.append((q_c * q_g * q_s).astype(np.float32))
        primary = dec.primary.reshape(-1).copy()
        if "rejected" in tr and tr["rejected"].size:
            primary[tr["rejected"]] = INVALID_REASONS.index("ray_gap")
        if method == "stereo" and ci == 1:
            cs = {"pixels": int(H * W), "points": 0, "decoded_fraction": dec.stats["valid"] / (H * W)}
        else:
            counts = np.bincount(primary + 1, minlength=len(INVALID_REASONS) + 1)
            cs = {
                "pixels": int(H * W),
                "points": int(pix.size),
                "valid_fraction": float(pix.size / (H * W)),
                "decoded_fraction": float(dec.stats["valid"] / (H * W)),
                "reasons": {name: float(counts[i + 1] / (H * W)) for i, name in enumerate(INVALID_REASONS)},
            }
        cs.update(
            refined_x_fraction=float(dec.stats["refined_x"] / max(dec.stats["valid"], 1)),
            white_clipped_fraction=float(dec.stats["white_clipped"] / (H * W)),
            phase_gamma=dec.stats["phase_gamma"],
            time_decode_s=dec.stats["time_s"],
        )
        for k in ("alpha", "kappa", "n_stereo"):
            if k in tr:
                cs[k] = tr[k]
        stats["cameras"][f"cam{ci}"] = cs
    points = np.concatenate(pts_l)
    stats.update(
        points=int(points.shape[0]),
        time_decode_s=t_dec,
        time_triangulate_s=t_tri,
        time_s=time.perf_counter() - t0,
    )
    return DecodedCloud(
        points_base=points,
        colors=np.concatenate(col_l),
        cam_id=np.concatenate(cam_l),
        pixel_index=np.concatenate(pix_l),
        quality=np.concatenate(q_l),
        image_size=(W, H),
        stats=stats,
    )


def _shifted_decode(dec: CameraDecode, pix: np.ndarray, dx: float) -> CameraDecode:
    """A copy of ``dec`` valid only at ``pix`` with the column code shifted by ``dx`` (sensitivity probe)."""
    valid = np.zeros_like(dec.valid)
    valid.reshape(-1)[pix] = True
    px = np.full_like(dec.proj_x, np.nan)
    px.reshape(-1)[pix] = dec.proj_x.reshape(-1)[pix] + np.float32(dx)
    return replace(dec, valid=valid, proj_x=px)


__all__ = [
    "REASON_BIT",
    "METHODS",
    "CameraDecode",
    "check_capture_for_decoding",
    "decode_capture",
    "PatternIndex",
    "decode_camera",
    "estimate_phase_gamma",
    "index_patterns",
]
