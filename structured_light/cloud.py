"""The decoded point cloud: output of decoding + triangulation, input of the coarse stage."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Reasons a camera pixel gives no point (bit flags in ``DecodedCloud`` masks).
INVALID_REASONS = ("shadow", "low_bit_contrast", "saturated", "code_outside", "inconsistent", "ray_gap")


@dataclass(frozen=True)
class DecodedCloud:
    """An organised point cloud in the base frame.

    Every point came from one camera pixel, so later stages can use image-space
    neighbours: ``cam_id`` and ``pixel_index`` (``v * width + u``) locate it.

    Attributes:
        points_base: (N, 3) float64 points, base frame, mm.
        colors: (N, 3) float32 grey colour in [0, 1] from the white frame.
        cam_id: (N,) int8 camera the point belongs to (0 or 1).
        pixel_index: (N,) int64 flat pixel index ``v * width + u`` in that camera.
        quality: (N,) float32 in [0, 1]; higher is better (bit contrast, ray gap).
        image_size: (width, height) of the cameras, px.
        stats: Summary: valid fraction per camera and per invalid reason, point
            counts, timings in seconds.
    """

    points_base: np.ndarray
    colors: np.ndarray
    cam_id: np.ndarray
    pixel_index: np.ndarray
    quality: np.ndarray
    image_size: tuple[int, int]
    stats: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.points_base.shape[0])

    def subset(self, mask: np.ndarray) -> DecodedCloud:
        """Points selected by a boolean mask or index array."""
        return DecodedCloud(
            points_base=self.points_base[mask],
            colors=self.colors[mask],
            cam_id=self.cam_id[mask],
            pixel_index=self.pixel_index[mask],
            quality=self.quality[mask],
            image_size=self.image_size,
            stats=dict(self.stats),
        )
