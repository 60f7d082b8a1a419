"""Reading a results folder (docs/results-format.md) into typed objects for the viewer.

Everything here is read-only: the viewer never writes into a results folder.
Readers of the stage modules (``pointcloud.pathio``, ``pose.export``) are used when
present; otherwise the documented column layout is parsed directly.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from globallocal.config import PipelineConfig
from pointcloud.types import LABEL_GROOVE, LABEL_PLATE, LABEL_SEAM, SeamPath
from pose.types import TorchPoses

log = logging.getLogger(__name__)

#: Files that make a results folder complete (the rest are optional).
REQUIRED_FILES = ("report.json", "config.json", "cloud.ply", "cloud_meta.npz", "coarse_path.csv")
PATH_COLUMNS = ("s_mm", "x_mm", "y_mm", "z_mm", "tx", "ty", "tz", "nx", "ny", "nz", "confidence")


@dataclass
class ResultSet:
    """One results folder loaded for display.

    Attributes:
        name: Display name (folder name).
        path: The folder.
        report: ``report.json`` as a dict.
        config: The ``PipelineConfig`` used (``config.json``; defaults if unreadable).
        points_base: (N, 3) float64 decoded cloud, base frame, mm.
        colors: (N, 3) float32 real (grey) colours in [0, 1].
        labels: (N,) int8 segment labels (``pointcloud.types.LABEL_*``).
        plane: (4,) main plate plane ``(nx, ny, nz, d)`` (unit normal out of the
            material), from the results or fitted to the plate points.
        coarse: The coarse path.
        fine: The fine (line-laser) path, or None.
        truth: The truth seam as a path (synthetic sets), or None.
        poses: Torch poses saved by the pipeline, or None.
        mesh: ``(vertices (V, 3), faces (F, 3))`` of the part (synthetic sets), or None.
        jobs: Job files in ``jobs/`` by file name.
    """

    name: str
    path: Path
    report: dict
    config: PipelineConfig
    points_base: np.ndarray
    colors: np.ndarray
    labels: np.ndarray
    plane: np.ndarray
    coarse: SeamPath
    fine: SeamPath | None = None
    truth: SeamPath | None = None
    poses: TorchPoses | None = None
    mesh: tuple[np.ndarray, np.ndarray] | None = None
    jobs: dict[str, Path] = field(default_factory=dict)


def is_result_dir(path: Path) -> bool:
    """True if ``path`` holds every required file of a results folder."""
    p = Path(path)
    return all((p / f).is_file() for f in REQUIRED_FILES)


def find_result_sets(root: Path) -> list[Path]:
    """The results folders in ``root``: itself, or its sub-folders (a batch result).

    Args:
        root: A results folder or a batch results folder.

    Returns:
        Sorted folders; empty if there are none.

    Raises:
        ValueError: ``root`` is not a folder.
    """
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"results folder not found: {root}")
    if is_result_dir(root):
        return [root]
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".") and is_result_dir(p))


def _read_csv(path: Path) -> tuple[list[str], np.ndarray]:
    with open(path) as f:
        header = f.readline().strip().lstrip("#").strip().split(",")
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    if data.shape[1] != len(header):
        raise ValueError(f"{path}: {len(header)} header columns but {data.shape[1]} data columns")
    return [h.strip() for h in header], data


def path_from_points(
    points: np.ndarray, *, normal: np.ndarray | None = None, source: str = "truth"
) -> SeamPath:
    """A :class:`SeamPath` through a polyline (tangents by finite differences).

    Args:
        points: (M, 3) polyline, mm.
        normal: (3,) joint normal for every point (default +Z).
        source: The path's ``source``.
    """
    pts = np.asarray(points, dtype=np.float64)
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    tan = np.gradient(pts, axis=0) if len(pts) > 1 else np.array([[1.0, 0.0, 0.0]])
    tan /= np.maximum(np.linalg.norm(tan, axis=1, keepdims=True), 1e-12)
    n = np.array([0.0, 0.0, 1.0]) if normal is None else np.asarray(normal, dtype=np.float64)
    return SeamPath(
        points_base=pts,
        tangents_base=tan,
        arc_length_mm=s,
        normals_base=np.tile(n / np.linalg.norm(n), (len(pts), 1)),
        confidence=np.ones(len(pts)),
        source=source,
    )


def read_path_csv(path: Path, *, source: str) -> SeamPath:
    """Read ``coarse_path.csv`` / ``fine_path.csv`` (columns of docs/results-format.md).

    Args:
        path: The CSV file.
        source: ``"coarse"`` or ``"fine"``.
    """
    try:
        from pointcloud import pathio  # the stage's own reader, once it exists

        return pathio.read_path_csv(path, source=source)
    except ImportError:
        pass
    header, data = _read_csv(Path(path))
    col = {h: i for i, h in enumerate(header)}
    missing = [c for c in PATH_COLUMNS if c not in col]
    if missing:
        raise ValueError(f"{path}: missing columns {', '.join(missing)}")

    def cols(*names: str) -> np.ndarray:
        return data[:, [col[n] for n in names]]

    groove = {h: data[:, i] for h, i in col.items() if h not in PATH_COLUMNS}
    return SeamPath(
        points_base=cols("x_mm", "y_mm", "z_mm"),
        tangents_base=cols("tx", "ty", "tz"),
        arc_length_mm=data[:, col["s_mm"]],
        normals_base=cols("nx", "ny", "nz"),
        confidence=data[:, col["confidence"]],
        source=source,
        groove=groove,
    )


def read_truth_csv(path: Path, *, normal: np.ndarray | None = None) -> SeamPath:
    """Read ``truth_seam.csv`` (``x_mm,y_mm,z_mm[,groove columns]``) as a path."""
    header, data = _read_csv(Path(path))
    col = {h: i for i, h in enumerate(header)}
    pts = data[:, [col["x_mm"], col["y_mm"], col["z_mm"]]]
    return path_from_points(pts, normal=normal, source="truth")


def poses_from_dict(d: dict) -> TorchPoses:
    """Torch poses from the JSON layout written by ``pose`` (or this package's stand-in).

    Accepts either ``{"T_base_tcp": [...], ...}`` (arrays per field) or
    ``{"poses": [{"T_base_tcp": ..., "motion": ..., ...}, ...], "params": {...}}``.
    """
    if "poses" in d and isinstance(d["poses"], list):
        rows = d["poses"]

        def get(key: str, default: object) -> list:
            return [r.get(key, default) for r in rows]

        motion_names = {"approach": 0, "weld": 1, "retract": 2}
        motion = [motion_names.get(m, m) if isinstance(m, str) else m for m in get("motion", 1)]
        T = np.asarray(get("T_base_tcp", None), dtype=np.float64)
        return TorchPoses(
            T_base_tcp=T.reshape(-1, 4, 4),
            motion=np.asarray(motion, np.int8),
            arc_on=np.asarray(get("arc_on", True), bool),
            speed_mm_s=np.asarray(get("speed_mm_s", np.nan), np.float64),
            station=np.asarray(get("station", -1), np.int64),
            s_mm=np.asarray([np.nan if v is None else v for v in get("s_mm", None)], np.float64),
            params=dict(d.get("params", {})),
        )
    return TorchPoses(
        T_base_tcp=np.asarray(d["T_base_tcp"], np.float64).reshape(-1, 4, 4),
        motion=np.asarray(d["motion"], np.int8),
        arc_on=np.asarray(d["arc_on"], bool),
        speed_mm_s=np.asarray(d["speed_mm_s"], np.float64),
        station=np.asarray(d["station"], np.int64),
        s_mm=np.asarray([np.nan if v is None else v for v in d["s_mm"]], np.float64),
        params=dict(d.get("params", {})),
    )


def _read_poses(path: Path) -> TorchPoses | None:
    if not path.is_file():
        return None
    try:
        from pose import export as pose_export  # the stage's own reader, once it exists

        reader = getattr(pose_export, "read_poses_json", None) or getattr(pose_export, "read_poses", None)
        if reader is not None:
            return reader(path)
    except ImportError:
        pass
    try:
        return poses_from_dict(json.loads(path.read_text()))
    except (KeyError, TypeError, ValueError) as exc:
        log.warning("%s: cannot read the torch poses (%s); they are recomputed", path, exc)
        return None


def _read_cloud(path: Path) -> tuple[np.ndarray, np.ndarray]:
    from structured_light._open3d import o3d

    pc = o3d.io.read_point_cloud(str(path))
    pts = np.asarray(pc.points, dtype=np.float64)
    if len(pts) == 0:
        raise ValueError(f"{path}: no points")
    cols = np.asarray(pc.colors, dtype=np.float32) if pc.has_colors() else np.full((len(pts), 3), 0.6, np.float32)
    return pts, cols


def fit_plane(points: np.ndarray) -> np.ndarray:
    """Least-squares plane ``(nx, ny, nz, d)`` with the normal's z >= 0 (up, toward the sensor).

    Args:
        points: (N, 3) points, N >= 3.
    """
    c = points.mean(axis=0)
    _, _, vt = np.linalg.svd(points - c, full_matrices=False)
    n = vt[-1]
    if n[2] < 0:
        n = -n
    return np.concatenate([n, [-float(n @ c)]])


def _plane(report: dict, meta: dict, points: np.ndarray, labels: np.ndarray) -> np.ndarray:
    for src in (meta, report.get("segmentation", {}), report):
        v = src.get("plane") if isinstance(src, dict) else None
        if v is not None and np.asarray(v).size == 4:
            return np.asarray(v, np.float64).reshape(4)
    plate = points[labels == LABEL_PLATE]
    if len(plate) < 3:
        plate = points[(labels != LABEL_GROOVE) & (labels != LABEL_SEAM)]
    return fit_plane(plate if len(plate) >= 3 else points)


def _read_mesh(report: dict, folder: Path) -> tuple[np.ndarray, np.ndarray] | None:
    cap = report.get("capture_dir")
    if not cap:
        return None
    cap_path = Path(cap)
    if not cap_path.is_absolute():
        cap_path = (folder / cap_path) if (folder / cap_path).exists() else cap_path
    ply = cap_path / "truth" / "part.ply"
    if not ply.is_file():
        return None
    import trimesh

    m = trimesh.load(ply, process=False)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def load_result_set(folder: Path) -> ResultSet:
    """Load one results folder.

    Args:
        folder: A folder written by ``globallocal run``.

    Raises:
        ValueError: The folder is incomplete or a file is unreadable (the
            message names the file).
    """
    folder = Path(folder)
    missing = [f for f in REQUIRED_FILES if not (folder / f).is_file()]
    if missing:
        raise ValueError(f"{folder} is not a complete results folder: missing {', '.join(missing)}")
    try:
        report = json.loads((folder / "report.json").read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{folder}/report.json: invalid JSON ({exc.msg})") from None
    try:
        config = PipelineConfig.load(folder / "config.json")
    except ValueError as exc:
        log.warning("%s; using the default configuration", exc)
        config = PipelineConfig()
    points, colors = _read_cloud(folder / "cloud.ply")
    with np.load(folder / "cloud_meta.npz", allow_pickle=False) as z:
        meta = {k: z[k] for k in z.files}
    labels = np.asarray(meta.get("labels", np.full(len(points), LABEL_PLATE)), np.int8)
    if len(labels) != len(points):
        raise ValueError(f"{folder}/cloud_meta.npz: {len(labels)} labels for {len(points)} points")
    plane = _plane(report, meta, points, labels)
    coarse = read_path_csv(folder / "coarse_path.csv", source="coarse")
    fine = read_path_csv(folder / "fine_path.csv", source="fine") if (folder / "fine_path.csv").is_file() else None
    truth = None
    if (folder / "truth_seam.csv").is_file():
        truth = read_truth_csv(folder / "truth_seam.csv", normal=plane[:3])
    jobs = {}
    if (folder / "jobs").is_dir():
        jobs = {p.name: p for p in sorted((folder / "jobs").iterdir()) if p.is_file()}
    return ResultSet(
        name=folder.name,
        path=folder,
        report=report,
        config=config,
        points_base=points,
        colors=colors,
        labels=labels,
        plane=plane,
        coarse=coarse,
        fine=fine,
        truth=truth,
        poses=_read_poses(folder / "poses.json"),
        mesh=_read_mesh(report, folder),
        jobs=jobs,
    )
