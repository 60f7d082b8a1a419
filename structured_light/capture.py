"""The capture set: what a structured-light scan delivers to the pipeline."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from structured_light.calibration import RigCalibration
from structured_light.patterns import Pattern


@dataclass(frozen=True)
class CaptureTruth:
    """Ground truth of a synthetic capture set (base frame, mm).

    Attributes:
        seam_base: (N, 3) dense seam polyline from start to end.
        corners_base: (K, 3) zig-zag corners (may be empty).
        plate_normal_base: (3,) unit main-plate normal.
        joint_normal_base: (3,) unit joint normal (fillet: bisector).
        groove: Per-seam-point (N,) arrays (see ``Workpiece.groove``).
        workpiece: The workpiece description (kind, parameters, seed, T_base_part).
        mesh_vertices: (V, 3) part mesh vertices, base frame, or None.
        mesh_faces: (F, 3) part mesh faces, or None.
        table_top_z_mm: Height of the backing table's top (a horizontal plane
            under the part, large enough to fill the view), base frame, mm.
    """

    seam_base: np.ndarray
    corners_base: np.ndarray
    plate_normal_base: np.ndarray
    joint_normal_base: np.ndarray
    groove: dict = field(default_factory=dict)
    workpiece: dict = field(default_factory=dict)
    mesh_vertices: np.ndarray | None = None
    mesh_faces: np.ndarray | None = None
    table_top_z_mm: float = 0.0


@dataclass(frozen=True)
class CaptureSet:
    """One structured-light capture of a workpiece.

    Attributes:
        images: ``(cam0_stack, cam1_stack)``; each (N, H, W) uint8 or uint16, one
            image per pattern in ``patterns`` order.
        patterns: The projected pattern descriptors, in capture order.
        calibration: The rig calibration (mm, base frame).
        bit_depth: 8 or 16.
        manifest: The manifest dictionary as read from disk (profile, seed...).
        truth: Ground truth for synthetic sets, else None.
    """

    images: tuple[np.ndarray, np.ndarray]
    patterns: tuple[Pattern, ...]
    calibration: RigCalibration
    bit_depth: int = 8
    manifest: dict = field(default_factory=dict)
    truth: CaptureTruth | None = None

    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the camera images, px."""
        h, w = self.images[0].shape[1:]
        return int(w), int(h)

    def index_of(self, kind: str, axis: str = "", bit: int = -1, inverse: bool = False) -> int | None:
        """Position of the first pattern matching the description, or None."""
        for i, p in enumerate(self.patterns):
            if p.kind == kind and (not axis or p.axis == axis) and p.bit == bit and p.inverse == inverse:
                return i
        return None
