"""The pipeline stages the viewer re-runs, and the error measures it shows.

The viewer re-runs the coarse stage's last two steps (seam points by the depth
rule, smoothing-spline path) from the saved cloud, labels and plate plane, the
torch poses from a path, and the job export. The stage modules (``pointcloud``,
``pose``) are used when they provide the functions; until then small stand-ins
here keep the viewer usable (they are marked ``_fallback``).
"""

from __future__ import annotations

import importlib
import json
import logging
from collections.abc import Callable

import numpy as np
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from globallocal.config import PipelineConfig
from pointcloud.types import LABEL_GROOVE, LABEL_SEAM, SeamPath
from pose.types import MOTION_APPROACH, MOTION_RETRACT, MOTION_WELD, TorchPoses

log = logging.getLogger(__name__)

#: Robot job formats offered for download: format -> file extension.
EXPORT_FORMATS: dict[str, str] = {
    "krl": ".src",
    "rapid": ".mod",
    "jbi": ".JBI",
    "ls": ".ls",
    "urscript": ".script",
    "csv": ".csv",
    "json": ".json",
}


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
    """Torch poses along a path with the given work and travel angles.

    Args:
        path: The seam path (M points).
        config: Pipeline configuration (pose section: stand-off, approach...).
        work_angle_deg: Work angle, degrees.
        travel_angle_deg: Travel angle (push positive), degrees.

    Returns:
        Poses including approach and retract.
    """
    fn = _find("pose.torch", "torch_poses")
    pc = config.pose
    if fn is not None:  # pragma: no cover - depends on the pose stage
        kwargs = dict(
            work_angle_deg=float(work_angle_deg),
            travel_angle_deg=float(travel_angle_deg),
            standoff_mm=pc.standoff_mm,
            approach_mm=pc.approach_mm,
            corner_blend_mm=pc.corner_blend_mm,
            weave_amplitude_mm=pc.weave_amplitude_mm,
            weave_frequency_hz=pc.weave_frequency_hz,
            speed_mm_s=config.export.speed_mm_s,
        )
        import inspect

        accepted = inspect.signature(fn).parameters
        if not any(p.kind == p.VAR_KEYWORD for p in accepted.values()):
            kwargs = {k: v for k, v in kwargs.items() if k in accepted}
        return fn(path, **kwargs)
    return _fallback_poses(path, pc, config.export.speed_mm_s, work_angle_deg, travel_angle_deg)


def _fallback_poses(path: SeamPath, pc, speed: float, work: float, travel: float) -> TorchPoses:  # noqa: ANN001
    """Stand-in torch poses: tool x along travel, tool z into the joint, tilted by the angles."""
    a = path.tangents_base
    n = path.normals_base
    z = -n
    y = np.cross(z, a)
    y /= np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)
    x = np.cross(y, z)
    R_seam = np.stack([x, y, z], axis=2)
    tilt = Rotation.from_euler("xy", [work, -travel], degrees=True).as_matrix()
    R = R_seam @ tilt
    M = len(path)
    T = np.tile(np.eye(4), (M + 2, 1, 1))
    T[1:-1, :3, :3] = R
    T[1:-1, :3, 3] = path.points_base
    T[0, :3, :3], T[0, :3, 3] = R[0], path.points_base[0] + n[0] * pc.approach_mm
    T[-1, :3, :3], T[-1, :3, 3] = R[-1], path.points_base[-1] + n[-1] * pc.approach_mm
    motion = np.full(M + 2, MOTION_WELD, np.int8)
    motion[0], motion[-1] = MOTION_APPROACH, MOTION_RETRACT
    arc = motion == MOTION_WELD
    arc[1] = False
    return TorchPoses(
        T_base_tcp=T,
        motion=motion,
        arc_on=arc,
        speed_mm_s=np.full(M + 2, float(speed)),
        station=np.concatenate([[-1], np.arange(M), [-1]]),
        s_mm=np.concatenate([[np.nan], path.arc_length_mm, [np.nan]]),
        params={"work_angle_deg": float(work), "travel_angle_deg": float(travel), "fallback": True},
    )


# ------------------------------------------------------------------ export
def available_formats() -> list[str]:
    """Job formats this installation can write (all of them once ``pose.export`` exists)."""
    if _find("pose.export", "export_job") is not None:  # pragma: no cover - depends on the pose stage
        return list(EXPORT_FORMATS)
    return ["csv", "json"]


def export_job(*, poses: TorchPoses, fmt: str, config: PipelineConfig, name: str) -> tuple[str, bytes]:
    """A robot job file for the poses, in memory.

    Args:
        poses: Torch poses.
        fmt: One of :data:`EXPORT_FORMATS`.
        config: Pipeline configuration (export section).
        name: Base file name (set name).

    Returns:
        ``(file_name, content)``; a format that writes several files (KRL .src +
        .dat, split programs) comes back as one zip file.
    """
    if fmt not in EXPORT_FORMATS:
        raise ValueError(f"unknown job format {fmt!r}; choose one of {', '.join(EXPORT_FORMATS)}")
    fn = _find("pose.export", "export_job")
    if fn is not None:  # pragma: no cover - depends on the pose stage
        return _real_export(fn, poses, fmt, config, name)
    if fmt == "csv":
        return f"{name}.csv", _poses_csv(poses).encode()
    if fmt == "json":
        return f"{name}.json", _poses_json(poses).encode()
    raise ValueError(f"job format {fmt!r} needs pose.export, which is not installed")


def _real_export(fn, poses, fmt, config, name):  # noqa: ANN001, ANN202
    import io
    import tempfile
    import zipfile
    from pathlib import Path

    with tempfile.TemporaryDirectory(prefix="globallocal-export-") as tmp:
        out = fn(poses, fmt=fmt, out_dir=Path(tmp), config=config.export)
        files = sorted(p for p in Path(tmp).rglob("*") if p.is_file())
        if not files and out is not None:
            files = [Path(out)]
        if len(files) == 1:
            return files[0].name, files[0].read_bytes()
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
            for f in files:
                zf.write(f, f.relative_to(tmp))
        return f"{name}_{fmt}.zip", buf.getvalue()


def poses_to_dict(poses: TorchPoses) -> dict:
    """JSON-ready dict of arrays (the layout :func:`web_viewer.results.poses_from_dict` reads)."""
    return {
        "units": "mm",
        "frame": "base",
        "T_base_tcp": np.round(poses.T_base_tcp, 9).tolist(),
        "motion": poses.motion.tolist(),
        "arc_on": poses.arc_on.tolist(),
        "speed_mm_s": poses.speed_mm_s.tolist(),
        "station": poses.station.tolist(),
        "s_mm": [None if not np.isfinite(v) else float(v) for v in poses.s_mm],
        "params": poses.params,
    }


def _poses_json(poses: TorchPoses) -> str:
    return json.dumps(poses_to_dict(poses), indent=1) + "\n"


def _poses_csv(poses: TorchPoses) -> str:
    q = Rotation.from_matrix(poses.T_base_tcp[:, :3, :3]).as_quat(scalar_first=True)
    lines = ["index,motion,arc_on,speed_mm_s,station,s_mm,x_mm,y_mm,z_mm,qw,qx,qy,qz"]
    for i in range(len(poses)):
        p = poses.T_base_tcp[i, :3, 3]
        lines.append(
            f"{i},{int(poses.motion[i])},{int(poses.arc_on[i])},{poses.speed_mm_s[i]:.3f},{int(poses.station[i])},"
            f"{poses.s_mm[i]:.4f},{p[0]:.4f},{p[1]:.4f},{p[2]:.4f},"
            + ",".join(f"{v:.9f}" for v in q[i])
        )
    return "\n".join(lines) + "\n"
