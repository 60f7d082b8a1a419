"""Triangulation of decoded projector coordinates into base-frame points (mm).

Two ways the paper's rig allows:

* **camera-projector**: the camera ray of a pixel against the projector
  *column plane* of its decoded column (``mode='plane'``, the row code only
  checks the result), or the closest point between the camera ray and the
  projector ray of the decoded (column, row) (``mode='ray'``);
* **camera-camera**: each pixel of one camera is matched to the sub-pixel
  position in the other camera that carries the same continuous projector code
  (Newton iterations on the bilinearly interpolated code maps), then the midpoint
  of the two rays.

Lens distortion: camera rays come from a per-camera table of undistorted
normalised coordinates (:func:`normalized_lut`), computed exactly with
:meth:`PinholeModel.normalized_from_pixels` (OpenCV ``undistortPoints``) on a grid
every ``LUT_STEP`` px and interpolated bilinearly in between (error about 3e-4 px
on the reference lens, 2e-5 mm at 500 mm). The projector's (decoded) coordinates
are undistorted the same way when it has distortion.

Frames: ``*_cam`` device frame of a camera (OpenCV, mm), ``*_base`` robot base.
"""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from structured_light.camera import PinholeModel
from structured_light.checks import check_points
from structured_light.cloud import DecodedCloud

if TYPE_CHECKING:
    from structured_light.decode import CameraDecode

log = logging.getLogger(__name__)

#: Grid spacing (px) of the exact undistortion samples behind the ray tables.
LUT_STEP = 8

_LUT_CACHE: dict[bytes, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}


def _lut_key(cam: PinholeModel) -> bytes:
    return cam.K.tobytes() + cam.dist.tobytes() + np.array([cam.width, cam.height]).tobytes()


def _coarse_grid(cam: PinholeModel) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(gu, gv, grid, lut): grid sample positions, (nv, nu, 2) exact normalised coords, full LUT."""
    key = _lut_key(cam)
    hit = _LUT_CACHE.get(key)
    if hit is not None:
        return hit
    s = LUT_STEP
    W, H = cam.width, cam.height
    nu = -(-W // s) + 2
    nv = -(-H // s) + 2
    # sample positions chosen so that cv2.resize's pixel-centre convention lines up:
    # full-res pixel u = s * (i + 0.5) - 0.5 - s for coarse index i
    gu = s * (np.arange(nu) + 0.5) - 0.5 - s
    gv = s * (np.arange(nv) + 0.5) - 0.5 - s
    G = np.stack(np.meshgrid(gu, gv), axis=-1).reshape(-1, 2)
    grid = cam.normalized_from_pixels(G, iterations=40).reshape(nv, nu, 2)
    full = cv2.resize(grid.astype(np.float32), (nu * s, nv * s), interpolation=cv2.INTER_LINEAR)
    lut = np.ascontiguousarray(full[s : s + H, s : s + W])
    if len(_LUT_CACHE) > 8:
        _LUT_CACHE.clear()
    _LUT_CACHE[key] = (gu, gv, grid, lut)
    return _LUT_CACHE[key]


def normalized_lut(cam: PinholeModel) -> np.ndarray:
    """(H, W, 2) float32 undistorted normalised coordinates (x/z, y/z) of every pixel centre.

    Cached per calibration (intrinsics, distortion, size).
    """
    if not cam.has_distortion:
        Kinv = np.linalg.inv(cam.K)
        u = np.arange(cam.width, dtype=np.float64)
        v = np.arange(cam.height, dtype=np.float64)
        uu, vv = np.meshgrid(u, v)
        out = np.empty((cam.height, cam.width, 2), np.float32)
        out[..., 0] = Kinv[0, 0] * uu + Kinv[0, 1] * vv + Kinv[0, 2]
        out[..., 1] = Kinv[1, 1] * vv + Kinv[1, 2]
        return out
    return _coarse_grid(cam)[3]


def normalized_at(cam: PinholeModel, pixels: np.ndarray) -> np.ndarray:
    """(N, 2) float64 undistorted normalised coordinates of sub-pixel positions.

    Bilinear interpolation of the exact undistortion grid (see module doc); exact
    (no interpolation) when the device has no distortion.
    """
    px = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if not cam.has_distortion:
        Kinv = np.linalg.inv(cam.K)
        return px @ Kinv[:2, :2].T + Kinv[:2, 2]
    gu, gv, grid, _ = _coarse_grid(cam)
    s = float(LUT_STEP)
    fu = (px[:, 0] - gu[0]) / s
    fv = (px[:, 1] - gv[0]) / s
    iu = np.clip(np.floor(fu).astype(np.int64), 0, len(gu) - 2)
    iv = np.clip(np.floor(fv).astype(np.int64), 0, len(gv) - 2)
    au = (fu - iu)[:, None]
    av = (fv - iv)[:, None]
    g00 = grid[iv, iu]
    g01 = grid[iv, iu + 1]
    g10 = grid[iv + 1, iu]
    g11 = grid[iv + 1, iu + 1]
    return (g00 * (1 - au) + g01 * au) * (1 - av) + (g10 * (1 - au) + g11 * au) * av


def ray_ray_midpoint(
    o1: np.ndarray, d1: np.ndarray, o2: np.ndarray, d2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Closest approach of pairs of 3D lines.

    Args:
        o1: (3,) or (N, 3) origins of the first rays, mm.
        d1: (N, 3) directions of the first rays (any length, non-zero).
        o2: (3,) or (N, 3) origins of the second rays, mm.
        d2: (N, 3) directions of the second rays.

    Returns:
        ``(midpoint, gap, s, t)``: (N, 3) midpoints of the closest points
        ``o1 + s d1`` and ``o2 + t d2``; (N,) distance between them (the rays'
        miss distance), mm; (N,) parameters ``s`` and ``t``. Parallel rays give
        NaN.
    """
    d1 = np.asarray(d1, dtype=np.float64).reshape(-1, 3)
    d2 = np.asarray(d2, dtype=np.float64).reshape(-1, 3)
    o1 = np.broadcast_to(np.asarray(o1, dtype=np.float64), d1.shape)
    o2 = np.broadcast_to(np.asarray(o2, dtype=np.float64), d2.shape)
    if d1.shape != d2.shape:
        raise ValueError(f"d1 and d2 must have the same shape, got {d1.shape} and {d2.shape}")
    w = o1 - o2
    a = np.einsum("ij,ij->i", d1, d1)
    b = np.einsum("ij,ij->i", d1, d2)
    c = np.einsum("ij,ij->i", d2, d2)
    d = np.einsum("ij,ij->i", d1, w)
    e = np.einsum("ij,ij->i", d2, w)
    den = a * c - b * b
    bad = den <= 1e-15 * a * c
    den = np.where(bad, np.nan, den)
    s = (b * e - c * d) / den
    t = (a * e - b * d) / den
    p1 = o1 + s[:, None] * d1
    p2 = o2 + t[:, None] * d2
    gap = np.linalg.norm(p1 - p2, axis=1)
    return 0.5 * (p1 + p2), gap, s, t


def ray_plane(o: np.ndarray, d: np.ndarray, n: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Parameters ``t`` with ``n . (o + t d) = c`` for (N, 3) rays and (N, 3) plane normals, (N,) offsets."""
    o = np.broadcast_to(np.asarray(o, dtype=np.float64), np.shape(d))
    num = c - np.einsum("ij,ij->i", n, o)
    den = np.einsum("ij,ij->i", n, d)
    return num / np.where(np.abs(den) < 1e-15, np.nan, den)


def _relative(dev: PinholeModel, cam: PinholeModel) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` with ``x_dev = R x_cam + t``."""
    T = dev.T_dev_base @ cam.T_base_dev
    return T[:3, :3], T[:3, 3]


def projector_normalized(projector: PinholeModel, proj_xy: np.ndarray) -> np.ndarray:
    """(N, 2) undistorted normalised coordinates of decoded projector pixels (N, 2)."""
    if projector.has_distortion:
        return projector.normalized_from_pixels(proj_xy, iterations=20)
    Kinv = np.linalg.inv(projector.K)
    xy = np.asarray(proj_xy, dtype=np.float64)
    return xy @ Kinv[:2, :2].T + Kinv[:2, 2]


def triangulate_projector_pixels(
    cam: PinholeModel,
    projector: PinholeModel,
    cam_xy_n: np.ndarray,
    proj_xy: np.ndarray,
    *,
    mode: str = "plane",
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Camera-projector triangulation of correspondences.

    Args:
        cam: The camera.
        projector: The projector.
        cam_xy_n: (N, 2) undistorted normalised camera coordinates.
        proj_xy: (N, 2) decoded projector pixel coordinates (column, row); the row
            may be NaN in ``plane`` mode (then no gap is computed: gap 0).
        mode: ``plane`` (camera ray against the column plane) or ``ray``
            (midpoint between camera ray and projector ray).

    Returns:
        ``(points_cam, gap_mm, depth_sens)``: (N, 3) points in the camera frame, mm;
        (N,) miss distance between camera ray and projector ray, mm; (N,) signed
        change of the camera-frame depth z per projector column, mm/px (plane
        mode; NaN in ray mode).
    """
    if mode not in ("plane", "ray"):
        raise ValueError(f"mode must be 'plane' or 'ray', got {mode!r}")
    xy = np.asarray(cam_xy_n, dtype=np.float64).reshape(-1, 2)
    pxy = np.asarray(proj_xy, dtype=np.float64).reshape(-1, 2)
    R, t = _relative(projector, cam)
    n = xy.shape[0]
    d = np.empty((n, 3))
    d[:, :2] = xy
    d[:, 2] = 1.0
    has_row = np.isfinite(pxy[:, 1])
    if projector.has_distortion:
        pn = np.full((n, 2), np.nan)
        pn[has_row] = projector_normalized(projector, pxy[has_row])
        if not has_row.all():
            Kinv = np.linalg.inv(projector.K)
            pn[~has_row, 0] = (pxy[~has_row, 0] - projector.K[0, 2]) * Kinv[0, 0]
    else:
        pn = np.empty((n, 2))
        fx, fy, cx, cy, sk = projector.K[0, 0], projector.K[1, 1], projector.K[0, 2], projector.K[1, 2], projector.K[0, 1]
        pn[:, 1] = (pxy[:, 1] - cy) / fy
        pn[:, 0] = (pxy[:, 0] - cx - sk * np.nan_to_num(pn[:, 1])) / fx
    # camera frame: projector centre C = -R^T t, projector ray e = R^T (xpn, ypn, 1)
    C = -R.T @ t
    if mode == "plane":
        r0d = d @ R[0]
        r2d = d @ R[2]
        xpn = pn[:, 0]
        den = r0d - xpn * r2d
        tt = (xpn * t[2] - t[0]) / np.where(np.abs(den) < 1e-15, np.nan, den)
        pts = d * tt[:, None]
        sens = ((t[2] * r0d - t[0] * r2d) / den**2) / projector.K[0, 0]
        gap = np.zeros(n)
        if has_row.any():
            # distance from the point to the projector ray (it lies in the column plane)
            pp = pts[has_row] @ R.T + t
            e = np.concatenate([pn[has_row], np.ones((int(has_row.sum()), 1))], axis=1)
            cr = np.cross(pp, e)
            gap[has_row] = np.linalg.norm(cr, axis=1) / np.linalg.norm(e, axis=1)
        return pts, gap, sens
    e = np.concatenate([pn, np.ones((n, 1))], axis=1) @ R  # R^T applied to row vectors
    mid, gap, _, _ = ray_ray_midpoint(np.zeros(3), d, C, e)
    return mid, gap, np.full(n, np.nan)


def to_base(cam: PinholeModel, points_cam: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points to the base frame."""
    T = cam.T_base_dev
    return points_cam @ T[:3, :3].T + T[:3, 3]


def _bilinear_codes(
    X: np.ndarray, Y: np.ndarray, u: np.ndarray, v: np.ndarray
) -> tuple[np.ndarray, ...]:
    """Bilinear values and Jacobian of two code maps at sub-pixel (u, v); NaN if a corner is invalid."""
    H, W = X.shape
    u = np.where(np.isfinite(u), u, -1e6)
    v = np.where(np.isfinite(v), v, -1e6)
    u0 = np.clip(np.floor(u), 0, W - 2).astype(np.int64)
    v0 = np.clip(np.floor(v), 0, H - 2).astype(np.int64)
    fu = (u - u0).astype(np.float32)
    fv = (v - v0).astype(np.float32)
    f00 = v0 * W + u0
    Xf = X.reshape(-1)
    Yf = Y.reshape(-1)
    out = []
    for M in (Xf, Yf):
        a = M[f00]
        b = M[f00 + 1]
        c = M[f00 + W]
        d = M[f00 + W + 1]
        val = (a * (1 - fu) + b * fu) * (1 - fv) + (c * (1 - fu) + d * fu) * fv
        du = (b - a) * (1 - fv) + (d - c) * fv
        dv = (c - a) * (1 - fu) + (d - b) * fu
        out += [val, du, dv]
    return tuple(out)


def match_codes(
    dec_a: CameraDecode,
    dec_b: CameraDecode,
    *,
    iterations: int = 3,
    tol_px: float = 0.05,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Match pixels of camera A to sub-pixel positions of camera B with equal projector codes.

    For each valid pixel of A with continuous code (x, y), a pixel of B with the
    same integer code (round(x), round(y)) starts Newton iterations on B's
    bilinearly interpolated code maps until B's code equals (x, y).

    Args:
        dec_a: Decode of camera A (needs column and row codes).
        dec_b: Decode of camera B.
        iterations: Newton iterations.
        tol_px: Final code residual allowed, projector px.

    Returns:
        ``(pix_a, uv_b, residual)``: (M,) flat pixel indices in A, (M, 2) float64
        sub-pixel (u, v) in B, (M,) float32 final code residual in projector px.
    """
    pw, ph = dec_b.proj_size
    Xb, Yb = dec_b.proj_x, dec_b.proj_y
    Hb, Wb = Xb.shape
    vb = np.flatnonzero(dec_b.valid.reshape(-1) & np.isfinite(Yb.reshape(-1)))
    if vb.size == 0:
        return np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.float32)
    cell_b = (
        np.clip(np.rint(Yb.reshape(-1)[vb]), 0, ph - 1).astype(np.int64) * pw
        + np.clip(np.rint(Xb.reshape(-1)[vb]), 0, pw - 1).astype(np.int64)
    )
    rep = np.full(pw * ph, -1, np.int64)
    rep[cell_b] = vb
    Xa = dec_a.proj_x.reshape(-1)
    Ya = dec_a.proj_y.reshape(-1)
    pa = np.flatnonzero(dec_a.valid.reshape(-1) & np.isfinite(Ya))
    xa = Xa[pa]
    ya = Ya[pa]
    cell_a = np.clip(np.rint(ya), 0, ph - 1).astype(np.int64) * pw + np.clip(np.rint(xa), 0, pw - 1).astype(np.int64)
    r = rep[cell_a]
    keep = r >= 0
    pa, xa, ya, r = pa[keep], xa[keep], ya[keep], r[keep]
    u = (r % Wb).astype(np.float32)
    v = (r // Wb).astype(np.float32)
    res = np.full(pa.size, np.inf, np.float32)
    for _ in range(iterations):
        X, Xu, Xv, Y, Yu, Yv = _bilinear_codes(Xb, Yb, u, v)
        rx = xa - X
        ry = ya - Y
        det = Xu * Yv - Xv * Yu
        det = np.where(np.abs(det) < 1e-6, np.nan, det)
        du = (Yv * rx - Xv * ry) / det
        dv = (-Yu * rx + Xu * ry) / det
        np.clip(du, -3.0, 3.0, out=du)
        np.clip(dv, -3.0, 3.0, out=dv)
        u = u + du
        v = v + dv
    X, _, _, Y, _, _ = _bilinear_codes(Xb, Yb, u, v)
    res = np.hypot(xa - X, ya - Y)
    inside = (u >= 0) & (u <= Wb - 1) & (v >= 0) & (v <= Hb - 1)
    ok = inside & (res <= tol_px)
    return pa[ok], np.stack([u[ok], v[ok]], axis=1).astype(np.float64), res[ok].astype(np.float32)


def write_cloud_ply(cloud: DecodedCloud, path: str | os.PathLike) -> Path:
    """Write a cloud as binary PLY (atomically: temporary file + rename).

    Vertex properties: ``x y z`` (double, base frame, mm), ``red green blue``
    (uchar, grey), plus ``cam_id`` (uchar), ``pixel_index`` (int) and ``quality``
    (float) so the file stays organised. open3d and most viewers read it (they
    ignore the extra properties).
    """
    path = Path(path)
    n = len(cloud)
    dt = np.dtype(
        [("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
         ("cam_id", "u1"), ("pixel_index", "<i4"), ("quality", "<f4")]
    )
    rec = np.empty(n, dt)
    rec["x"], rec["y"], rec["z"] = cloud.points_base.T
    rgb = np.clip(np.rint(cloud.colors * 255.0), 0, 255).astype(np.uint8)
    rec["red"], rec["green"], rec["blue"] = rgb.T
    rec["cam_id"] = cloud.cam_id
    rec["pixel_index"] = cloud.pixel_index
    rec["quality"] = cloud.quality
    header = (
        "ply\nformat binary_little_endian 1.0\n"
        "comment globallocal decoded cloud, base frame, mm\n"
        f"comment image_size {cloud.image_size[0]} {cloud.image_size[1]}\n"
        f"element vertex {n}\n"
        "property double x\nproperty double y\nproperty double z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "property uchar cam_id\nproperty int pixel_index\nproperty float quality\n"
        "end_header\n"
    ).encode("ascii")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.resolve().parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(header)
            f.write(rec.tobytes())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_cloud_ply(path: str | os.PathLike) -> DecodedCloud:
    """Read a PLY written by :func:`write_cloud_ply` back into a :class:`DecodedCloud`."""
    path = Path(path)
    data = path.read_bytes()
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        raise ValueError(f"{path} is not a PLY file")
    header = data[:end].decode("ascii", "replace").splitlines()
    n = next((int(h.split()[2]) for h in header if h.startswith("element vertex")), None)
    size = next((tuple(int(x) for x in h.split()[2:4]) for h in header if h.startswith("comment image_size")), (0, 0))
    if n is None or "property int pixel_index" not in header:
        raise ValueError(f"{path} is not a globallocal decoded cloud (no vertex count or pixel_index)")
    dt = np.dtype(
        [("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
         ("cam_id", "u1"), ("pixel_index", "<i4"), ("quality", "<f4")]
    )
    rec = np.frombuffer(data, dt, count=n, offset=end + len(b"end_header\n"))
    pts = np.stack([rec["x"], rec["y"], rec["z"]], axis=1)
    col = np.stack([rec["red"], rec["green"], rec["blue"]], axis=1).astype(np.float32) / 255.0
    return DecodedCloud(
        points_base=check_points(pts, name=f"{path} points"),
        colors=col,
        cam_id=rec["cam_id"].astype(np.int8),
        pixel_index=rec["pixel_index"].astype(np.int64),
        quality=rec["quality"].astype(np.float32),
        image_size=(int(size[0]), int(size[1])),
    )


def cloud_to_open3d(cloud: DecodedCloud):  # noqa: ANN201 - open3d type
    """An ``open3d.geometry.PointCloud`` with the points (mm) and grey colours."""
    from structured_light._open3d import o3d

    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.ascontiguousarray(cloud.points_base, dtype=np.float64))
    pc.colors = o3d.utility.Vector3dVector(np.ascontiguousarray(cloud.colors, dtype=np.float64))
    return pc
