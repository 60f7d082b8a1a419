"""Import open3d with its libusb dependency satisfied.

open3d's wheels link ``libusb-1.0.so.0``, which a fresh Debian machine lacks.
If the system library is missing, the copy shipped by the PyPI wheel
``libusb-package`` is loaded first (RTLD_GLOBAL), so ``import open3d`` works
without root. ``make setup`` also installs Debian's ``libusb-1.0-0`` when it can.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging

log = logging.getLogger(__name__)


def _preload_libusb() -> None:
    try:
        ctypes.CDLL("libusb-1.0.so.0", mode=ctypes.RTLD_GLOBAL)
        return
    except OSError:
        pass
    try:
        import libusb_package

        path = libusb_package.get_library_path()
    except Exception as exc:  # pragma: no cover - depends on the machine
        log.debug("libusb-package unavailable: %s", exc)
        return
    if path is not None:
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)


_preload_libusb()

import open3d as o3d  # noqa: E402

o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)

__all__ = ["o3d"]
