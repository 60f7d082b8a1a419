"""The pipeline stages the viewer re-runs, and the error measures it shows.

The viewer re-runs the coarse stage's last two steps (seam points by the depth
rule, smoothing-spline path) from the saved cloud, labels and plate plane, the
torch poses from a path (``pose.step``), and the job export (``pose.export``).
"""

from __future__ import annotations

import importlib
import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from globallocal.config import PipelineConfig
from pointcloud.types import LABEL_GROOVE, LABEL_SEAM, SeamPath
from pose.types import TorchPoses

log = logging.getLogger(__name__)

def _find(module: str, *names: str) -> Callable | None:
    """The first function ``names`` of ``module`` that exists, else None."""
    try:
        mod = importlib.import_module(module)
    except ImportError:
        return None
    for n in names:
        fn = getattr(mod, n, None)
        if callable(fn):
            return fn
    return None


# ------------------------------------------------------------------ errors
def station_deviation(path: SeamPath, truth: SeamPath) -> np.ndarray:
    """Deviation of each path point from the closest point of the truth polyline.

    Args:
        path: Path with M points.
        truth: Dense truth polyline (T points, T >= 2).

    Returns:
        (M, 3) vectors ``path_point - closest_truth_point``, mm.
    """
    p = np.asarray(path.points_base, np.float64)
    t = np.asarray(truth.points_base, np.float64)
    if len(p) == 0:
        return np.zeros((0, 3))
    _, idx = cKDTree(t).query(p)
    best = p - t[idx]
    best_d = np.linalg.norm(best, axis=1)
    for off in (-1, 0):  # the two segments next to the closest vertex
        i0 = np.clip(idx + off, 0, len(t) - 2)
        a, b = t[i0], t[i0 + 1]
        ab = b - a
        u = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18), 0, 1)
        dev = p - (a + u[:, None] * ab)
        d = np.linalg.norm(dev, axis=1)
        better = d < best_d
        best[better], best_d[better] = dev[better], d[better]
    return best


def accuracy(path: SeamPath, truth: SeamPath, *, within_mm: float = 1.0) -> dict:
    """Accuracy of a path against the truth seam.

    Args:
        path: The measured path.
        truth: The truth seam.
        within_mm: Distance for completeness.

    Returns:
        ``rmse_mm`` [x, y, z], ``max_mm`` [x, y, z], ``rmse_3d_mm``, ``completeness``
        (fraction of the truth length within ``within_mm`` of the path).
    """
    dev = station_deviation(path, truth)
    if len(dev) == 0:
        return {"rmse_mm": [np.nan] * 3, "max_mm": [np.nan] * 3, "rmse_3d_mm": np.nan, "completeness": 0.0}
    d_truth, _ = cKDTree(path.points_base).query(truth.points_base)
    seg = np.linalg.norm(np.diff(truth.points_base, axis=0), axis=1)
    covered = (d_truth[:-1] <= within_mm) & (d_truth[1:] <= within_mm)
    return {
        "rmse_mm": np.sqrt(np.mean(dev**2, axis=0)).tolist(),
        "max_mm": np.abs(dev).max(axis=0).tolist(),
        "rmse_3d_mm": float(np.sqrt(np.mean(np.sum(dev**2, axis=1)))),
        "completeness": float(seg[covered].sum() / max(seg.sum(), 1e-12)),
    }


# ------------------------------------------------------------ coarse stage
def recompute_coarse(
    *,
    points_base: np.ndarray,
    labels: np.ndarray,
    plane: np.ndarray,
    config: PipelineConfig,
    depth_ratio: float,
    smoothing: float | None,
) -> tuple[SeamPath, np.ndarray]:
    """Re-run the seam-point rule and the path fit on a segmented cloud.

    Args:
        points_base: (N, 3) cloud, mm.
        labels: (N,) segment labels; groove and seam points are the candidates.
        plane: (4,) main plate plane ``(nx, ny, nz, d)``, unit normal out of the material.
        config: The pipeline configuration (seam and path sections).
        depth_ratio: Keep groove points with depth >= ratio x h_max (paper: 0.92).
        smoothing: Spline smoothing weight m in (0, 1]; None = the paper's
            ``m = 1 / (1 + h^3 / 6)``.

    Returns:
        ``(path, labels)``: the coarse path and the relabelled (N,) labels (seam
        points are the groove points that pass the rule).
    """
    seam_cfg = config.seam.model_copy(update={"depth_ratio": float(depth_ratio)})
    path_cfg = config.path.model_copy(update={"smoothing": smoothing})
    seam_fn = _find("pointcloud.seam", "seam_points", "extract_seam_points")
    fit_fn = _find("pointcloud.path", "fit_path", "fit_seam_path")
    if seam_fn is not None and fit_fn is not None:  # pragma: no cover - depends on the coarse stage
        return _real_coarse(seam_fn, fit_fn, points_base, labels, plane, seam_cfg, path_cfg)
    return _fallback_coarse(points_base, labels, plane, seam_cfg, path_cfg)


def _real_coarse(seam_fn, fit_fn, points, labels, plane, seam_cfg, path_cfg):  # noqa: ANN001, ANN202
    from pointcloud.types import Segmentation

    n = np.asarray(plane[:3], np.float64)
    depth = -(points @ n + plane[3])
    cand = np.isin(labels, (LABEL_GROOVE, LABEL_SEAM))
    seg_labels = np.where(labels == LABEL_SEAM, LABEL_GROOVE, labels).astype(np.int8)
    seg = Segmentation(labels=seg_labels, plane=np.asarray(plane, np.float64), depth_mm=np.where(cand, depth, 0.0))
    seam = seam_fn(points, seg, config=seam_cfg)
    seam_mask = getattr(seam, "mask", None)
    seam_pts = getattr(seam, "points_base", seam)
    path = fit_fn(np.asarray(seam_pts), config=path_cfg, normal=n)
    new_labels = seg_labels.copy()
    if seam_mask is not None:
        new_labels[np.asarray(seam_mask)] = LABEL_SEAM
    return path, new_labels


def _fallback_coarse(points, labels, plane, seam_cfg, path_cfg):  # noqa: ANN001, ANN202
    """Stand-in coarse stage: local depth rule, principal-axis ordering, smoothing splines."""
    from scipy.interpolate import make_smoothing_spline

    n = np.asarray(plane[:3], np.float64)
    cand_idx = np.flatnonzero(np.isin(labels, (LABEL_GROOVE, LABEL_SEAM)))
    if len(cand_idx) < 10:
        raise ValueError(f"only {len(cand_idx)} groove points: no seam to fit")
    cand = points[cand_idx]
    depth = -(cand @ n + plane[3])
    c = cand.mean(axis=0)
    flat = cand - np.outer((cand - c) @ n, n)
    _, _, vt = np.linalg.svd(flat - flat.mean(axis=0), full_matrices=False)
    axis = vt[0]
    t = (cand - c) @ axis
    # h_max per window along the seam direction (robust percentile)
    win = max(seam_cfg.window_mm, 1.0)
    bins = np.floor((t - t.min()) / win).astype(np.int64)
    hmax = np.zeros(bins.max() + 1)
    for b in np.unique(bins):
        hmax[b] = np.percentile(depth[bins == b], seam_cfg.hmax_percentile)
    keep = depth >= seam_cfg.depth_ratio * hmax[bins]
    if keep.sum() < 10:
        raise ValueError("fewer than 10 seam points pass the depth rule")
    new_labels = np.where(labels == LABEL_SEAM, LABEL_GROOVE, labels).astype(np.int8)
    new_labels[cand_idx[keep]] = LABEL_SEAM
    sp, st = cand[keep], t[keep]
    # average into 0.5 mm bins along t so the spline abscissa is strictly increasing
    b = np.floor((st - st.min()) / 0.5).astype(np.int64)
    ub, inv = np.unique(b, return_inverse=True)
    cnt = np.bincount(inv).astype(np.float64)
    tb = np.bincount(inv, st) / cnt
    pb = np.stack([np.bincount(inv, sp[:, k]) / cnt for k in range(3)], axis=1)
    if len(ub) < 5:
        raise ValueError("seam shorter than 2.5 mm")
    h = float(np.mean(np.diff(tb)))
    m = path_cfg.smoothing if path_cfg.smoothing is not None else 1.0 / (1.0 + h**3 / 6.0)
    m = float(np.clip(m, 1e-6, 1.0))
    lam = (1.0 - m) / m  # m sum (y - f)^2 + (1 - m) int f''^2  ->  lam = (1 - m) / m
    splines = [make_smoothing_spline(tb, pb[:, k], lam=max(lam, 1e-12)) for k in range(3)]
    dense_t = np.linspace(tb[0], tb[-1], max(int((tb[-1] - tb[0]) / 0.05), 10))
    dense = np.stack([s(dense_t) for s in splines], axis=1)
    s_dense = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    s_out = np.arange(0.0, s_dense[-1], path_cfg.step_mm)
    t_out = np.interp(s_out, s_dense, dense_t)
    pts = np.stack([s(t_out) for s in splines], axis=1)
    tan = np.stack([s.derivative()(t_out) for s in splines], axis=1)
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    path = SeamPath(
        points_base=pts,
        tangents_base=tan,
        arc_length_mm=s_out,
        normals_base=np.tile(n, (len(pts), 1)),
        confidence=np.ones(len(pts)),
        source="coarse",
        info={"smoothing_m": m, "h_mm": h, "n_seam_points": int(keep.sum()), "fallback": True},
    )
    return path, new_labels


# ------------------------------------------------------------- torch poses
def compute_poses(*, path: SeamPath, config: PipelineConfig, work_angle_deg: float, travel_angle_deg: float) -> TorchPoses:
    """Torch poses along a path (``pose.step.poses_from_config``) with the angles overridden.

    Args:
        path: The seam path (M stations).
        config: Pipeline configuration (pose and export sections: stand-off, approach, speeds...).
        work_angle_deg: Work angle, degrees.
        travel_angle_deg: Travel angle (push > 0), degrees.

    Returns:
        Poses including approach and retract.
    """
    from pose.step import poses_from_config

    pose = {**config.pose.model_dump(), "work_angle_deg": float(work_angle_deg),
            "travel_angle_deg": float(travel_angle_deg)}
    return poses_from_config(path, pose, config.export.model_dump())


# ------------------------------------------------------------------ export
def available_formats() -> list[str]:
    """Job formats offered for download (``pose.jobspec.FORMATS``)."""
    from pose.jobspec import FORMATS

    return list(FORMATS)


def export_job(*, poses: TorchPoses, fmt: str, config: PipelineConfig, name: str) -> tuple[str, bytes]:
    """A robot job file for the poses, in memory (``pose.export.render_job``).

    Args:
        poses: Torch poses.
        fmt: A format of ``pose.jobspec.FORMATS``.
        config: Pipeline configuration (export section: limits, workspace box...).
        name: Program name (sanitised to the controller's limits by the writer).

    Returns:
        ``(file_name, content)``; a job of several files (KRL .src + .dat, split
        sub-programs) comes back as one zip file.

    Raises:
        ValueError: unknown format, or a pose the controller would reject (e.g.
            outside the workspace box; the message names the station).
    """
    import io
    import zipfile

    from pose.export import render_job
    from pose.step import export_options_from

    exp = config.export.model_dump()
    files = render_job(poses, fmt, name=name, options=export_options_from(exp, fmt))
    if len(files) == 1:
        (fname, text), = files.items()
        return fname, text.encode()
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for fname, text in files.items():
            zf.writestr(fname, text)
    first = next(iter(files))
    return f"{Path(first).stem}_{fmt}.zip", buf.getvalue()
