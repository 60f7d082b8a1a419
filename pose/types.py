"""Typed torch poses."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MOTION_APPROACH = 0
MOTION_WELD = 1
MOTION_RETRACT = 2


@dataclass(frozen=True)
class TorchPoses:
    """Torch (TCP) poses along a seam, base frame, mm.

    Attributes:
        T_base_tcp: (K, 4, 4) TCP poses; tool z points into the joint.
        motion: (K,) int8 ``MOTION_APPROACH`` / ``MOTION_WELD`` / ``MOTION_RETRACT``.
        arc_on: (K,) bool, the arc is on while moving to this pose.
        speed_mm_s: (K,) travel speed toward this pose, mm/s.
        station: (K,) int index into the seam path (-1 for approach/retract).
        s_mm: (K,) arc length of the station along the seam (NaN for approach/retract).
        params: The welder's parameters used (work/travel angle in deg, stand-off mm...).
    """

    T_base_tcp: np.ndarray
    motion: np.ndarray
    arc_on: np.ndarray
    speed_mm_s: np.ndarray
    station: np.ndarray
    s_mm: np.ndarray
    params: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.T_base_tcp.shape[0])
