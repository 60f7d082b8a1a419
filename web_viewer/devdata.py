"""A results folder built from ground truth, for developing and testing the viewer.

It has exactly the layout of docs/results-format.md but its content comes from
the virtual rig's truth instead of the pipeline: the cloud is the renderer's
per-pixel truth (plus noise), the labels come from the truth geometry, and the
coarse and fine paths are the truth seam with small planted errors. Use the real
``globallocal run`` for anything but viewer development.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from globallocal.capture_io import atomic_dir, replace_dir, write_capture_set, write_json_atomic
from globallocal.config import PipelineConfig, SimulateConfig
from pointcloud.pathio import path_from_polyline, write_path_csv
from pointcloud.types import LABEL_GROOVE, LABEL_OTHER, LABEL_PLATE, LABEL_REJECTED, LABEL_SEAM, SeamPath
from pose.step import poses_and_jobs
from web_viewer.stages import accuracy

log = logging.getLogger(__name__)


def _perturbed(truth: np.ndarray, normal: np.ndarray, *, step_mm: float, amp_mm: float, rng: np.random.Generator,
               source: str) -> SeamPath:
    seg = np.linalg.norm(np.diff(truth, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    s_out = np.arange(0.0, s[-1], step_mm)
    pts = np.stack([np.interp(s_out, s, truth[:, k]) for k in range(3)], axis=1)
    phase = rng.uniform(0, 2 * np.pi, 3)
    wobble = amp_mm * np.sin(2 * np.pi * s_out[:, None] / 37.0 + phase) + rng.normal(0, amp_mm / 4, pts.shape)
    return path_from_polyline(pts + wobble, normal, step_mm=step_mm, source=source)


def write_dev_results(
    out: Path,
    *,
    workpiece: str = "zigzag",
    seed: int = 1,
    capture_dir: Path | None = None,
    max_points: int = 120_000,
) -> Path:
    """Write a results folder for a synthetic workpiece from its ground truth.

    Args:
        out: Results folder to create (replaced if it exists).
        workpiece: Workpiece kind.
        seed: Placement and noise seed.
        capture_dir: Where to write the capture set (default ``out``'s sibling
            ``<out.name>_capture``); ``report.json`` points to it for the part mesh.
        max_points: Points kept in the cloud (random subset of both cameras).

    Returns:
        The results folder.
    """
    from globallocal.simulate import simulate_capture
    from structured_light._open3d import o3d
    from structured_light.render import render_pixel_truth, scene_caster_for

    out = Path(out)
    capture_dir = Path(capture_dir) if capture_dir is not None else out.with_name(f"{out.name}_capture")
    rng = np.random.default_rng(seed)
    t0 = time.perf_counter()
    capture, wp = simulate_capture(SimulateConfig(workpiece=workpiece, profile="test", noise="clean", seed=seed))
    write_capture_set(capture, capture_dir, force=True)
    t_sim = time.perf_counter() - t0
    caster = scene_caster_for(wp)
    pts_l, cam_l, pix_l, part_l = [], [], [], []
    for cam_id, cam in enumerate(capture.calibration.cameras):
        pt = render_pixel_truth(caster, cam, capture.calibration.projector)
        ok = pt.lit.ravel() & (pt.cos_incidence.ravel() > 0.05)
        idx = np.flatnonzero(ok)
        pts_l.append(pt.points_base.reshape(-1, 3)[idx])
        pix_l.append(idx)
        cam_l.append(np.full(len(idx), cam_id, np.int8))
        part_l.append(pt.is_part.ravel()[idx])
    pts = np.concatenate(pts_l)
    pick = rng.permutation(len(pts))[: min(max_points, len(pts))]
    pick.sort()
    pts = pts[pick] + rng.normal(0.0, 0.04, (len(pick), 3))
    cam_id = np.concatenate(cam_l)[pick]
    pix = np.concatenate(pix_l)[pick]
    is_part = np.concatenate(part_l)[pick]
    # labels from the truth: plate top plane through the plate points, groove below it
    n = np.asarray(wp.plate_normal_base, np.float64)
    h = pts @ n
    top = np.median(h[is_part])
    depth = top - h
    d_seam, _ = cKDTree(wp.seam_base).query(pts)
    labels = np.full(len(pts), LABEL_OTHER, np.int8)
    labels[is_part & (depth < 0.4)] = LABEL_PLATE
    labels[is_part & (depth >= 0.4)] = LABEL_GROOVE
    labels[is_part & (depth >= 0.4) & (d_seam < 1.2)] = LABEL_SEAM
    outl = rng.random(len(pts)) < 0.01
    pts[outl] += rng.normal(0.0, 3.0, (int(outl.sum()), 3))
    labels[outl] = LABEL_REJECTED
    grey = np.clip(0.55 + 0.1 * rng.standard_normal(len(pts)), 0.05, 1.0).astype(np.float32)
    grey[~is_part] *= 0.6
    plane = np.concatenate([n, [-top]])

    cfg = PipelineConfig()
    truth = path_from_polyline(wp.seam_base, wp.joint_normal_base, step_mm=0.25, source="truth")
    coarse = _perturbed(wp.seam_base, wp.joint_normal_base, step_mm=1.0, amp_mm=0.15, rng=rng, source="coarse")
    fine = _perturbed(wp.seam_base, wp.joint_normal_base, step_mm=2.0, amp_mm=0.03, rng=rng, source="fine")
    groove_cols = ("top_width_mm", "depth_mm", "angle_deg", "gap_mm", "misalignment_mm")
    s_truth = truth.arc_length_mm
    fine = SeamPath(**{**fine.__dict__, "groove": {
        k: np.interp(fine.arc_length_mm, s_truth, np.asarray(wp.groove[k])) for k in groove_cols if k in wp.groove
    }})
    report = {
        "capture_dir": str(capture_dir.resolve()),
        "workpiece": workpiece,
        "synthetic_stand_in": True,
        "refined": True,
        "accuracy": {
            "coarse": accuracy(coarse, truth),
            "fine": accuracy(fine, truth),
            "fine_vs_coarse": accuracy(fine, coarse),
        },
        "timings_s": {"simulate": t_sim, "decode": 0.0, "segment": 0.0, "seam_points": 0.0, "path": 0.0},
        "counts": {"cloud_points": int(len(pts)), "seam_points": int((labels == LABEL_SEAM).sum()),
                   "coarse_stations": len(coarse), "fine_stations": len(fine)},
        "segmentation": {"plane": plane.tolist()},
        "warnings": ["stand-in results built from ground truth (web_viewer.devdata)"],
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out) as tmp_name:
        tmp = Path(tmp_name) / "set"
        tmp.mkdir()
        (tmp / "config.json").write_text(cfg.to_json() + "\n")
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        pc.colors = o3d.utility.Vector3dVector(np.repeat(grey[:, None], 3, axis=1).astype(np.float64))
        o3d.io.write_point_cloud(str(tmp / "cloud.ply"), pc, write_ascii=False)
        np.savez_compressed(tmp / "cloud_meta.npz", cam_id=cam_id, pixel_index=pix,
                            quality=np.ones(len(pts), np.float32), labels=labels)
        write_path_csv(coarse, tmp / "coarse_path.csv")
        write_path_csv(fine, tmp / "fine_path.csv")
        step = poses_and_jobs(fine, pose=cfg.pose.model_dump(), export=cfg.export.model_dump(), results_dir=tmp,
                              formats=("krl", "csv"))
        report["counts"]["poses"] = len(step.poses)
        report["timings_s"].update(step.timings_s)
        (tmp / "truth_seam.csv").write_bytes((capture_dir / "truth" / "seam.csv").read_bytes())
        write_json_atomic(tmp / "report.json", report)  # last: marks the folder complete
        replace_dir(tmp, out)
    log.info("wrote stand-in results %s (%d points)", out, len(pts))
    return out


def ensure_dev_batch(root: Path, *, sets: tuple[tuple[str, int], ...] = (("zigzag", 1), ("straight", 2)),
                     max_points: int = 60_000) -> Path:
    """A batch results folder ``root/results/<kind>`` of stand-in sets, built once and reused.

    Args:
        root: Cache folder (captures go to ``root/captures``).
        sets: ``(workpiece, seed)`` per set.
        max_points: Cloud points per set.

    Returns:
        ``root/results``.
    """
    from globallocal.batch import is_complete

    res = Path(root) / "results"
    for kind, seed in sets:
        if not is_complete(res / kind):
            write_dev_results(res / kind, workpiece=kind, seed=seed, capture_dir=Path(root) / "captures" / kind,
                              max_points=max_points)
    return res
