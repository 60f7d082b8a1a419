"""Benchmark of Gray-code decoding + triangulation against the virtual rig's mesh truth.

Usage::

    .venv/bin/python bench/bench_decode.py [--sets DIR] [--repeat 3] [--skip-opencv] [--json out.json]

Capture sets (reference profile, straight workpiece, seed 0) are looked for in
``--sets`` as ``ref_straight`` (shop noise, Gray code), ``ref_straight_ps4``
(shop noise, plus 4-step phase shift) and ``ref_straight_harsh`` (harsh noise);
missing ones are rendered first (about 35-50 s each). Truth: the part mesh of
the set plus the backing table rebuilt from ``workpiece.json``, ray cast per
camera pixel with :func:`structured_light.render.render_pixel_truth`.

Figures:

* flat plate region: pixels whose true surface is the top face of a plate,
  eroded by 10 px (0.7 mm) from every edge; RMS distance of their points to the
  true surface (open3d ``RaycastingScene.compute_distance``);
* fraction of all points within 0.5 mm of the surface; outlier fraction (> 1 mm);
* completeness: pixels with a point / pixels that see a projector-lit surface
  (``lit`` and cos(incidence) > 0.05);
* decode + triangulation time with the images in memory (best and median of
  ``--repeat``; the first call also builds the per-camera undistortion tables),
  PNG load time, megapixel-patterns per second;
* OpenCV contrib ``cv2.structured_light.GrayCodePattern.decode`` on the same
  42 Gray images per camera, in its own virtual environment (``--cv-venv``,
  created with ``opencv-contrib-python-headless`` if missing).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from globallocal.capture_io import read_capture_set, write_capture_set  # noqa: E402
from globallocal.config import SimulateConfig  # noqa: E402
from globallocal.simulate import simulate_capture  # noqa: E402
from structured_light import triangulate as tri  # noqa: E402
from structured_light._open3d import o3d  # noqa: E402
from structured_light.capture import CaptureSet  # noqa: E402
from structured_light.decode import decode_capture  # noqa: E402
from structured_light.render import PixelTruth, SceneCaster, render_pixel_truth  # noqa: E402

SETS = {
    "ref_straight": dict(noise="shop", phase_steps=0),
    "ref_straight_ps4": dict(noise="shop", phase_steps=4),
    "ref_straight_harsh": dict(noise="harsh", phase_steps=0),
}


def ensure_set(folder: Path, name: str) -> Path:
    out = folder / name
    if (out / "manifest.json").is_file():
        return out
    print(f"rendering {out} ...", flush=True)
    cfg = SimulateConfig(workpiece="straight", profile="reference", seed=0, **SETS[name])
    cap, _ = simulate_capture(cfg)
    write_capture_set(cap, out, force=True)
    return out


def truth_scene(cap: CaptureSet) -> tuple[SceneCaster, np.ndarray]:
    """Caster of part + backing table (rebuilt as in workpieces.make_workpiece), and the plate normal."""
    import trimesh

    t = cap.truth
    p = t.workpiece["params"]
    ext = max(p["length_mm"], p["width_mm"]) * 1.5
    table = trimesh.creation.box(extents=[ext * 2, ext * 2, 20.0])
    table.apply_translation([0.0, 0.0, t.table_top_z_mm - 10.0])
    verts = np.concatenate([t.mesh_vertices, table.vertices])
    faces = np.concatenate([t.mesh_faces, np.asarray(table.faces) + len(t.mesh_vertices)])
    labels = np.concatenate([np.ones(len(t.mesh_faces), np.int8), np.zeros(len(table.faces), np.int8)])
    return SceneCaster(verts, faces, labels), np.asarray(t.plate_normal_base, dtype=np.float64)


def flat_mask(tr: PixelTruth, plate_normal: np.ndarray, erode_px: int = 10) -> np.ndarray:
    """Pixels on the plates' top faces, at least ``erode_px`` from any other surface."""
    n = tr.normals_base.reshape(-1, 3).astype(np.float64)
    top = tr.is_part.ravel() & (n @ plate_normal > 0.99999)
    # the top faces are the highest faces with the plate normal
    off = tr.points_base.reshape(-1, 3) @ plate_normal
    if top.any():
        top &= off > np.nanmax(off[top]) - 1.0
    m = top.reshape(tr.hit.shape).astype(np.uint8)
    k = cv2.getStructuringElement(cv2.MORPH_RECT, (2 * erode_px + 1, 2 * erode_px + 1))
    return cv2.erode(m, k).astype(bool)


def evaluate(cloud, truths, scene_caster: SceneCaster, plate_normal: np.ndarray) -> dict:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        o3d.core.Tensor(scene_caster.vertices.astype(np.float32)), o3d.core.Tensor(scene_caster.faces.astype(np.uint32))
    )
    # float32 distance queries: points relative to a local origin keep precision
    dist = scene.compute_distance(o3d.core.Tensor(cloud.points_base.astype(np.float32))).numpy().astype(np.float64)
    out = {"points": len(cloud)}
    flat_d = []
    comp_num = comp_den = 0
    for ci, tr in enumerate(truths):
        m = cloud.cam_id == ci
        pix = cloud.pixel_index[m]
        fm = flat_mask(tr, plate_normal).ravel()
        flat_d.append(dist[m][fm[pix]])
        lit = (tr.lit & (tr.cos_incidence > 0.05)).ravel()
        if m.any():
            comp_num += int(lit[pix].sum())
            comp_den += int(lit.sum())
    flat_d = np.concatenate(flat_d)
    out["flat_points"] = int(flat_d.size)
    out["flat_rms_mm"] = float(np.sqrt(np.mean(flat_d**2))) if flat_d.size else float("nan")
    out["flat_within_0.5mm"] = float(np.mean(flat_d <= 0.5)) if flat_d.size else float("nan")
    out["within_0.5mm"] = float(np.mean(dist <= 0.5))
    out["outliers_1mm"] = float(np.mean(dist > 1.0))
    out["completeness"] = comp_num / max(comp_den, 1)
    return out


def time_decode(cap: CaptureSet, repeat: int, **kw) -> dict:
    tri._LUT_CACHE.clear()
    t = time.perf_counter()
    cloud = decode_capture(cap, **kw)
    cold = time.perf_counter() - t
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        cloud = decode_capture(cap, **kw)
        times.append(time.perf_counter() - t)
    return {"cloud": cloud, "cold_s": cold, "best_s": min(times), "median_s": float(np.median(times))}


CV_SCRIPT = textwrap.dedent(
    """
    import json, sys, time
    import cv2, numpy as np
    folder, cols, rows = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    m = json.load(open(folder + "/manifest.json"))
    pats = m["patterns"]
    def find(kind, axis="", bit=-1, inv=False):
        for p in pats:
            if p["kind"] == kind and p["axis"] == axis and p["bit"] == bit and p["inverse"] == inv:
                return p["file"]
        raise SystemExit("missing pattern")
    t = time.perf_counter()
    imgs, whites, blacks = [], [], []
    for cam in ("cam0", "cam1"):
        seq = []
        for axis, n in (("x", cols), ("y", rows)):
            for b in range(n):
                for inv in (False, True):
                    seq.append(cv2.imread(f"{folder}/{cam}/" + find("gray", axis, b, inv), cv2.IMREAD_GRAYSCALE))
        imgs.append(seq)
        whites.append(cv2.imread(f"{folder}/{cam}/" + find("white"), cv2.IMREAD_GRAYSCALE))
        blacks.append(cv2.imread(f"{folder}/{cam}/" + find("black"), cv2.IMREAD_GRAYSCALE))
    t_load = time.perf_counter() - t
    proj_w, proj_h = int(sys.argv[4]), int(sys.argv[5])
    gc = cv2.structured_light.GrayCodePattern.create(proj_w, proj_h)
    assert gc.getNumberOfPatternImages() == len(imgs[0]), (gc.getNumberOfPatternImages(), len(imgs[0]))
    t = time.perf_counter()
    ok, disp = gc.decode(imgs, None, blacks, whites, cv2.structured_light.DECODE_3D_UNDERWORLD)
    t_dec = time.perf_counter() - t
    print(json.dumps({"ok": bool(ok), "decode_s": t_dec, "load_s": t_load, "images_per_camera": len(imgs[0]),
                      "cv_version": cv2.__version__}))
    """
)


def opencv_contrib(folder: Path, cap: CaptureSet, venv: Path) -> dict:
    py = venv / "bin" / "python"
    if not py.exists():
        print(f"creating {venv} with opencv-contrib-python-headless ...", flush=True)
        r = subprocess.run([sys.executable, "-m", "venv", str(venv)], capture_output=True, text=True)
        if r.returncode != 0:
            return {"skipped": f"cannot create venv {venv}: {r.stderr.strip()[-200:]}"}
        r = subprocess.run(
            [str(py), "-m", "pip", "install", "-q", "opencv-contrib-python-headless", "numpy"],
            capture_output=True, text=True,
        )
        if r.returncode != 0:
            return {"skipped": f"pip install opencv-contrib-python-headless failed: {r.stderr.strip()[-300:]}"}
    from structured_light.patterns import n_bits

    pw, ph = cap.calibration.projector.width, cap.calibration.projector.height
    with tempfile.NamedTemporaryFile("w", suffix=".py", delete=False) as f:
        f.write(CV_SCRIPT)
        script = f.name
    r = subprocess.run(
        [str(py), script, str(folder), str(n_bits(pw)), str(n_bits(ph)), str(pw), str(ph)],
        capture_output=True, text=True,
    )
    Path(script).unlink(missing_ok=True)
    if r.returncode != 0:
        return {"skipped": f"OpenCV contrib run failed: {r.stderr.strip()[-300:]}"}
    return json.loads(r.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=Path, default=Path("/tmp/globallocal-decode-bench"))
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-opencv", action="store_true")
    ap.add_argument("--cv-venv", type=Path, default=Path("/tmp/cvcontrib-venv"))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    args.sets.mkdir(parents=True, exist_ok=True)
    rows: list[tuple[str, str, str]] = []
    res: dict = {}

    # ---------------------------------------------------------------- speed
    gray_dir = ensure_set(args.sets, "ref_straight")
    t = time.perf_counter()
    cap = read_capture_set(gray_dir)
    t_load = time.perf_counter() - t
    n_img, H, W = cap.images[0].shape
    mp_patterns = 2 * n_img * W * H / 1e6
    res["load_png_s"] = t_load
    for method in ("both", "projector"):
        tm = time_decode(cap, args.repeat, method=method)
        res[f"time_{method}"] = {k: v for k, v in tm.items() if k != "cloud"}
        rows.append((f"decode + triangulate, method={method} (2 x {n_img} x {W}x{H}, in memory)",
                     f"{tm['best_s']:.2f} s best, {tm['median_s']:.2f} s median, {tm['cold_s']:.2f} s first call",
                     "<= 1.0 s"))
        rows.append((f"  megapixel-patterns / s ({method})", f"{mp_patterns / tm['best_s']:.0f}", ""))
    tm = time_decode(cap, args.repeat, method="both", robust=True)
    res["time_both_robust"] = {k: v for k, v in tm.items() if k != "cloud"}
    rows.append(("decode + triangulate, method=both --robust", f"{tm['best_s']:.2f} s best", ""))
    rows.append(("PNG load (2 x 44 images, 4 threads)", f"{t_load:.2f} s", "reported separately"))
    if args.skip_opencv:
        res["opencv_contrib"] = {"skipped": "--skip-opencv"}
    else:
        res["opencv_contrib"] = opencv_contrib(gray_dir, cap, args.cv_venv)
    cv = res["opencv_contrib"]
    if "decode_s" in cv:
        ratio = cv["decode_s"] / res["time_both"]["best_s"]
        rows.append((f"OpenCV contrib GrayCodePattern.decode {cv['cv_version']} (2 x {cv['images_per_camera']} images, disparity only)",
                     f"{cv['decode_s']:.2f} s", f"ours (both, incl. triangulation) is {ratio:.1f}x faster"))
    else:
        rows.append(("OpenCV contrib GrayCodePattern.decode", "skipped", cv.get("skipped", "")))

    # ------------------------------------------------------------- accuracy
    scene, plate_n = truth_scene(cap)
    truths = [render_pixel_truth(scene, c, cap.calibration.projector) for c in cap.calibration.cameras]
    acc = {}
    for name, kw in (("gray", {}), ("gray_projector", {"method": "projector"}), ("gray_stereo", {"method": "stereo"})):
        acc[name] = evaluate(decode_capture(cap, **kw), truths, scene, plate_n)
    del cap
    ps_dir = ensure_set(args.sets, "ref_straight_ps4")
    cap_ps = read_capture_set(ps_dir)
    acc["phase"] = evaluate(decode_capture(cap_ps), truths, scene, plate_n)
    acc["phase"]["gamma"] = decode_capture(cap_ps, method="projector").stats["cameras"]["cam0"]["phase_gamma"]
    del cap_ps
    harsh_dir = ensure_set(args.sets, "ref_straight_harsh")
    cap_h = read_capture_set(harsh_dir)
    acc["harsh_robust"] = evaluate(decode_capture(cap_h, robust=True), truths, scene, plate_n)
    acc["harsh_plain"] = evaluate(decode_capture(cap_h), truths, scene, plate_n)
    del cap_h
    res["accuracy"] = acc
    g, p = acc["gray"], acc["phase"]
    rows += [
        ("flat plate RMS to surface, shop, phase shift (both)", f"{p['flat_rms_mm']:.3f} mm", "<= 0.05 mm"),
        ("flat plate RMS to surface, shop, Gray code alone (both)", f"{g['flat_rms_mm']:.3f} mm", "<= 0.15 mm"),
        ("  Gray alone, projector only / stereo only",
         f"{acc['gray_projector']['flat_rms_mm']:.3f} / {acc['gray_stereo']['flat_rms_mm']:.3f} mm", ""),
        ("points within 0.5 mm, shop, Gray / phase", f"{100 * g['within_0.5mm']:.2f} % / {100 * p['within_0.5mm']:.2f} %",
         ">= 99 %"),
        ("completeness vs projector-lit pixels, shop, Gray / phase",
         f"{100 * g['completeness']:.2f} % / {100 * p['completeness']:.2f} %", ">= 97 %"),
        ("harsh outliers > 1 mm, --robust", f"{100 * acc['harsh_robust']['outliers_1mm']:.3f} %", "<= 0.5 %"),
        ("  harsh outliers > 1 mm, plain / completeness robust",
         f"{100 * acc['harsh_plain']['outliers_1mm']:.3f} % / {100 * acc['harsh_robust']['completeness']:.2f} %", ""),
        ("points (shop, Gray, both)", f"{g['points']:,}", ""),
    ]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    print(f"\n| {'figure'.ljust(w0)} | {'measured'.ljust(w1)} | target |")
    print(f"|{'-' * (w0 + 2)}|{'-' * (w1 + 2)}|---|")
    for a, b, c in rows:
        print(f"| {a.ljust(w0)} | {b.ljust(w1)} | {c} |")
    if args.json:
        args.json.write_text(json.dumps(res, indent=2, default=float) + "\n")


if __name__ == "__main__":
    main()
