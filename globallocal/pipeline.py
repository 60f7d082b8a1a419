"""The pipeline: a capture set in, a results folder out (docs/results-format.md).

:func:`run_capture` reads like the method (seed 002, Fig. 3):

1. ``load``        read the capture set (skipped when a :class:`CaptureSet` is given);
2. ``decode``      Gray-code decoding and triangulation (``structured_light.decode``);
3. ``preprocess``  crop, grid down-sampling, outliers, normals;
4. ``segment``     RANSAC plate plane, backing table, groove (or fillet web);
5. ``seam_points`` the local ``d >= 0.92 h_max`` rule, one seam point per section;
6. ``path``        ordering and the smoothing-spline path, resampled every 1 mm;
7. ``accuracy``    path against the truth seam, for synthetic sets;
8. ``write``       the results folder, atomically.

Each step is timed (``report['timings_s'][step]``) and reported to ``progress``
with its name when it ends. Later stages (line-laser refinement, torch poses,
job export) go in as further steps between ``path`` and ``accuracy`` /
``write``: add a ``with steps.step("name"):`` block to :func:`run_capture`.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import logging
import os
import shutil
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from globallocal.capture_io import (
    GROOVE_COLUMNS,
    atomic_dir,
    read_capture_set,
    replace_dir,
    write_json_atomic,
)
from globallocal.config import PipelineConfig
from globallocal.metrics import path_accuracy
from pointcloud.path import fit_path
from pointcloud.preprocess import PreparedCloud, preprocess_cloud
from pointcloud.seam import SeamPoints, extract_seam_points
from pointcloud.segmentation import segment_cloud
from pointcloud.types import LABEL_GROOVE, LABEL_PLATE, LABEL_REJECTED, LABEL_SEAM, SeamPath, Segmentation
from structured_light.capture import CaptureSet, CaptureTruth
from structured_light.cloud import DecodedCloud

log = logging.getLogger(__name__)

DECODER_MODULE = "structured_light.decode"


class PipelineError(ValueError):
    """The pipeline cannot run on this input (one line, shown by the CLI)."""


# ------------------------------------------------------------------ timing
@dataclass
class Steps:
    """Times named steps and tells ``progress`` when each one ends."""

    progress: Callable[..., None] | None = None
    timings_s: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def step(self, name: str) -> Iterator[None]:
        t0 = time.perf_counter()
        try:
            yield
        finally:
            self.timings_s[name] = self.timings_s.get(name, 0.0) + time.perf_counter() - t0
        log.debug("step %s: %.3f s", name, self.timings_s[name])
        if self.progress is not None:
            self.progress(name)


# ------------------------------------------------------------------ stages
def decode_cloud(capture: CaptureSet, config: PipelineConfig) -> DecodedCloud:
    """Decode and triangulate a capture set with ``structured_light.decode.decode_capture``.

    The decoder is looked up when called, so the pipeline runs as soon as it is
    installed; without it a :class:`PipelineError` says so.
    """
    if importlib.util.find_spec(DECODER_MODULE) is None:
        raise PipelineError(f"the decoder ({DECODER_MODULE}) is not available in this installation")
    fn = getattr(importlib.import_module(DECODER_MODULE), "decode_capture", None)
    if fn is None:
        raise PipelineError(f"{DECODER_MODULE} has no decode_capture()")
    params = inspect.signature(fn).parameters
    kwargs = {k: v for k, v in config.decode.model_dump().items() if k in params}
    cloud = fn(capture, **kwargs)
    if not isinstance(cloud, DecodedCloud):
        raise PipelineError(f"decode_capture returned {type(cloud).__name__}, not a DecodedCloud")
    return cloud


@dataclass(frozen=True)
class CoarseResult:
    """Everything the coarse stage produced.

    Attributes:
        prepared: The pre-processed cloud (base frame, mm).
        segmentation: Labels of ``prepared`` and the plate plane(s).
        seam: Seam points (one per section) and the mask of the rule's points.
        path: The coarse :class:`SeamPath` (``source='coarse'``).
        labels: (N,) int8 labels of ``prepared`` with the seam points marked.
    """

    prepared: PreparedCloud
    segmentation: Segmentation
    seam: SeamPoints
    path: SeamPath
    labels: np.ndarray


def coarse_stage(cloud: DecodedCloud, config: PipelineConfig, steps: Steps) -> CoarseResult:
    """Pre-processing, segmentation, seam points and path of one decoded cloud (steps 3-6)."""
    pre, seg_cfg = config.preprocess, config.segment
    with steps.step("preprocess"):
        prepared = preprocess_cloud(
            cloud,
            crop_min_mm=pre.crop_min_mm,
            crop_max_mm=pre.crop_max_mm,
            grid_step_mm=pre.grid_step_mm,
            voxel_mm=pre.voxel_mm,
            outlier_method=pre.outlier_method,
            outlier_k=pre.outlier_k,
            outlier_neighbors=pre.outlier_neighbors,
            outlier_std=pre.outlier_std,
            outlier_floor=pre.outlier_floor,
            up=seg_cfg.up,
            min_points=pre.min_points,
        )
    with steps.step("segment"):
        seg = segment_cloud(prepared.points, min_points=pre.min_points, **seg_cfg.model_dump())
    with steps.step("seam_points"):
        seam = extract_seam_points(prepared.points, seg, normals=prepared.normals, config=config.seam)
    with steps.step("path"):
        path = fit_path(seam.points_base, normal=seam.normal, confidence=seam.confidence, config=config.path)
        path.info["joint"] = seg.joint
    labels = seg.labels.copy()
    labels[seam.mask] = LABEL_SEAM
    return CoarseResult(prepared=prepared, segmentation=seg, seam=seam, path=path, labels=labels)


# ------------------------------------------------------------------ report
def coarse_accuracy(path: SeamPath, truth: CaptureTruth) -> dict:
    """``accuracy.coarse`` of the report (see :func:`globallocal.metrics.path_accuracy`)."""
    corners = path.points_base[path.corner_indices] if len(path.corner_indices) else np.zeros((0, 3))
    return path_accuracy(path.points_base, truth.seam_base, path_corners=corners, truth_corners=truth.corners_base)


def _errors_along(path: SeamPath, truth: CaptureTruth) -> dict:
    from globallocal.metrics import closest_on_polyline

    _, d = closest_on_polyline(path.points_base, truth.seam_base)
    return {"s_mm": np.round(path.arc_length_mm, 4).tolist(), "error_mm": np.round(d, 5).tolist()}


def build_report(
    coarse: CoarseResult,
    cloud: DecodedCloud,
    *,
    truth: CaptureTruth | None,
    manifest: dict,
    capture_dir: Path | None,
    timings_s: dict,
) -> dict:
    """The ``report.json`` dictionary."""
    seg, path, seam = coarse.segmentation, coarse.path, coarse.seam
    lab = coarse.labels
    report: dict = {
        "capture_dir": None if capture_dir is None else str(Path(capture_dir).resolve()),
        "workpiece": manifest.get("workpiece") or (truth.workpiece.get("kind") if truth is not None else None),
        "rig_profile": manifest.get("rig_profile"),
        "noise": manifest.get("noise"),
        "seed": manifest.get("seed"),
        "joint": seg.joint,
        "refined": False,
        "decode_source": cloud.stats.get("source", "decode_capture") if isinstance(cloud.stats, dict) else None,
        "accuracy": {},
        "timings_s": dict(timings_s),
        "counts": {
            "decoded_points": len(cloud),
            "preprocessed_points": len(coarse.prepared),
            "grid_points": int(len(coarse.prepared.grid_index)),
            "plate_points": int(np.sum(lab == LABEL_PLATE)),
            "groove_points": int(np.sum((lab == LABEL_GROOVE) | (lab == LABEL_SEAM))),
            "seam_points": int(seam.mask.sum()),
            "sections": len(seam),
            "path_points": len(path),
            "corners": int(len(path.corner_indices)),
        },
        "segmentation": {
            "plane": seg.plane.tolist(),
            "plane2": None if seg.plane2 is None else np.asarray(seg.plane2).tolist(),
            "inlier_ratio": seg.info.get("plane_inlier_ratio"),
            "ransac_iterations": seg.info.get("ransac_iterations"),
            "plane_rms_mm": seg.info.get("plane_rms_mm"),
            "table_plane": seg.info.get("table_plane"),
        },
        "path": {
            "length_mm": path.length_mm,
            "smoothing_m": path.info.get("m"),
            "smoothing_lam": path.info.get("lam"),
            "corner_points_mm": np.round(path.points_base[path.corner_indices], 4).tolist(),
            "h_max_median_mm": seam.info.get("h_max_median_mm"),
        },
        "preprocess": {k: coarse.prepared.info[k] for k in ("stride", "footprint_mm", "outliers_removed")},
        "warnings": [],
    }
    if truth is not None:
        report["accuracy"]["coarse"] = coarse_accuracy(path, truth)
        report["errors_along"] = {"coarse": _errors_along(path, truth)}
    if len(path.corner_indices) and truth is not None and len(truth.corners_base) != len(path.corner_indices):
        report["warnings"].append(
            f"{len(path.corner_indices)} corners detected, the truth has {len(truth.corners_base)}"
        )
    if float(np.mean(path.confidence)) < 0.5:
        report["warnings"].append(f"low mean path confidence {float(np.mean(path.confidence)):.2f}")
    return report


# ------------------------------------------------------------------ writing
def _write_cloud(folder: Path, cloud: DecodedCloud, coarse: CoarseResult) -> None:
    """``cloud.ply`` (grid-sampled decoded cloud) and ``cloud_meta.npz`` (per point of the PLY)."""
    from structured_light._open3d import o3d

    pre = coarse.prepared
    gi = pre.grid_index
    labels = np.full(len(gi), LABEL_REJECTED, np.int8)
    pos = np.searchsorted(gi, pre.index)
    labels[pos] = coarse.labels
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points_base[gi]))
    pc.colors = o3d.utility.Vector3dVector(np.clip(np.asarray(cloud.colors[gi], np.float64), 0.0, 1.0))
    if not o3d.io.write_point_cloud(str(folder / "cloud.ply"), pc, write_ascii=False):
        raise OSError(f"cannot write {folder / 'cloud.ply'}")
    seg = coarse.segmentation
    np.savez(
        folder / "cloud_meta.npz",
        cam_id=np.asarray(cloud.cam_id)[gi],
        pixel_index=np.asarray(cloud.pixel_index)[gi],
        quality=np.asarray(cloud.quality)[gi],
        labels=labels,
        plane=np.asarray(seg.plane, np.float64),
        plane2=np.asarray(seg.plane2 if seg.plane2 is not None else np.full(4, np.nan), np.float64),
        stride=np.int64(pre.stride),
    )


def _write_truth_seam(folder: Path, truth: CaptureTruth, capture_dir: Path | None) -> None:
    src = None if capture_dir is None else Path(capture_dir) / "truth" / "seam.csv"
    if src is not None and src.is_file():
        shutil.copyfile(src, folder / "truth_seam.csv")
        return
    cols = [truth.seam_base] + [np.asarray(truth.groove[c])[:, None] for c in GROOVE_COLUMNS if c in truth.groove]
    names = ["x_mm", "y_mm", "z_mm"] + [c for c in GROOVE_COLUMNS if c in truth.groove]
    np.savetxt(folder / "truth_seam.csv", np.concatenate(cols, axis=1), delimiter=",", header=",".join(names),
               comments="", fmt="%.9f")


def write_results(
    out_dir: Path,
    *,
    config: PipelineConfig,
    report: dict,
    cloud: DecodedCloud,
    coarse: CoarseResult,
    truth: CaptureTruth | None,
    capture_dir: Path | None,
) -> Path:
    """Write the results folder atomically (temporary sibling folder renamed into place)."""
    from pointcloud.pathio import write_path_csv

    out_dir = Path(out_dir)
    out_dir.resolve().parent.mkdir(parents=True, exist_ok=True)
    with atomic_dir(out_dir) as tmp_name:
        tmp = Path(tmp_name) / "set"
        tmp.mkdir()
        (tmp / "config.json").write_text(config.to_json() + "\n")
        _write_cloud(tmp, cloud, coarse)
        write_path_csv(coarse.path, tmp / "coarse_path.csv")
        if truth is not None:
            _write_truth_seam(tmp, truth, capture_dir)
        write_json_atomic(tmp / "report.json", report)  # last: a folder without it is incomplete
        for f in tmp.iterdir():
            os.chmod(f, 0o644)
        os.chmod(tmp, 0o755)
        replace_dir(tmp, out_dir)
    return out_dir


# ------------------------------------------------------------------ the run
def run_cloud(
    cloud: DecodedCloud,
    config: PipelineConfig | None = None,
    out_dir: str | os.PathLike | None = None,
    *,
    truth: CaptureTruth | None = None,
    manifest: dict | None = None,
    capture_dir: str | os.PathLike | None = None,
    steps: Steps | None = None,
    progress: Callable[..., None] | None = None,
) -> tuple[dict, CoarseResult]:
    """Run the coarse stage on a decoded cloud and optionally write the results folder.

    Args:
        cloud: The decoded cloud (base frame, mm).
        config: Pipeline configuration (defaults otherwise).
        out_dir: Results folder to write, or None.
        truth: Ground truth for the accuracy figures, or None.
        manifest: The capture's manifest (workpiece, profile...), for the report.
        capture_dir: The capture set folder, for the report and ``truth_seam.csv``.
        steps: Step timer to continue (``run_capture`` passes its own).
        progress: Called with each step's name when it ends (if ``steps`` is None).

    Returns:
        ``(report, coarse_result)``.
    """
    config = config or PipelineConfig()
    steps = steps or Steps(progress)
    coarse = coarse_stage(cloud, config, steps)
    # later stages (line-laser refinement, torch poses, job export) go here as further steps
    with steps.step("accuracy"):
        timings = dict(steps.timings_s)
        # decode to the last stage (loading and writing are not part of it)
        timings["total"] = sum(v for k, v in timings.items() if k not in ("load", "write"))
        timings["coarse"] = sum(timings.get(k, 0.0) for k in ("segment", "seam_points", "path"))
        report = build_report(coarse, cloud, truth=truth, manifest=manifest or {},
                              capture_dir=None if capture_dir is None else Path(capture_dir), timings_s=timings)
    if out_dir is not None:
        with steps.step("write"):
            write_results(Path(out_dir), config=config, report=report, cloud=cloud, coarse=coarse, truth=truth,
                          capture_dir=None if capture_dir is None else Path(capture_dir))
    return report, coarse


def run_capture(
    capture: str | os.PathLike | CaptureSet,
    config: PipelineConfig | None = None,
    out_dir: str | os.PathLike | None = None,
    *,
    progress: Callable[..., None] | None = None,
) -> dict:
    """Run the pipeline on one capture set and write its results folder.

    Args:
        capture: A capture set folder or a loaded :class:`CaptureSet`.
        config: Pipeline configuration (defaults otherwise).
        out_dir: Results folder (written atomically, replaced if it exists), or
            None to only compute the report.
        progress: Called with each step's name (``load``, ``decode``,
            ``preprocess``, ``segment``, ``seam_points``, ``path``, ``accuracy``,
            ``write``) when it ends.

    Returns:
        The report (``report.json``).

    Raises:
        ValueError: bad input (unreadable capture set, no decoder, empty or tiny
            cloud, no plane, no groove, seam too short) - one line each.
    """
    config = config or PipelineConfig()
    steps = Steps(progress)
    capture_dir: Path | None = None
    with steps.step("load"):
        if isinstance(capture, CaptureSet):
            cap = capture
        else:
            capture_dir = Path(capture)
            cap = read_capture_set(capture_dir)
    with steps.step("decode"):
        cloud = decode_cloud(cap, config)
    report, _ = run_cloud(cloud, config, out_dir, truth=cap.truth, manifest=cap.manifest,
                          capture_dir=capture_dir, steps=steps)
    return report
