"""Benchmark of ``globallocal calibrate`` against the virtual rig's truth (issue 10).

Usage::

    .venv/bin/python bench/bench_calibration.py [--profile reference] [--noise shop] [--seed 0]
        [--views 36] [--coded 8] [--laser-views 30] [--sets DIR] [--json out.json] [--keep]

Renders a calibration set (a 15x12 checkerboard with 6 mm squares on the table
seen by the robot-held rig at seeded poses, the Gray codes in the coded views,
and a 13x10 board with 2.6 mm squares seen by the line-laser sensor with its
stripe), unless ``--sets DIR`` already holds it, runs every calibration step
(``globallocal.calibrate.RUNNERS``) and compares the result with the truth:

* focal lengths (relative, %) and principal points (px) of both cameras;
* stereo baseline (mm), translation and rotation of the stereo extrinsics;
* projector focal length (%), principal point, camera-projector extrinsics;
* hand-eye ``T_flange_cam0`` (mm, deg) per method, and ``T_base_cam0``;
* line laser: camera intrinsics, light-plane normal (deg) and offset ``C`` (mm),
  laser hand-eye (mm, deg);
* reprojection RMS of every device (px), and the run times.

Each figure is printed next to the issue's target with PASS / FAIL; ``--json``
writes them all. The set is written under ``--sets`` (default: a temporary
folder, deleted unless ``--keep``).
"""

from __future__ import annotations

import argparse
import json
import logging
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from globallocal import calibrate as cal  # noqa: E402
from globallocal.calib_io import read_calibration_set  # noqa: E402
from globallocal.capture_io import write_json_atomic  # noqa: E402

#: (figure, target, comparison) of issue 10's "done when".
TARGETS = {
    "cam0 fx error %": (0.1, "abs<="), "cam0 fy error %": (0.1, "abs<="),
    "cam1 fx error %": (0.1, "abs<="), "cam1 fy error %": (0.1, "abs<="),
    "cam0 principal point error px": (1.0, "<="), "cam1 principal point error px": (1.0, "<="),
    "stereo baseline error mm": (0.05, "abs<="),
    "projector fx error %": (0.5, "abs<="), "projector fy error %": (0.5, "abs<="),
    "hand-eye translation error mm": (0.1, "<="), "hand-eye rotation error deg": (0.05, "<="),
    "light plane normal error deg": (0.05, "<="),
    "laser hand-eye translation error mm": (0.1, "<="), "laser hand-eye rotation error deg": (0.05, "<="),
    "cam0 reprojection RMS px": (0.3, "<="), "cam1 reprojection RMS px": (0.3, "<="),
    "stereo reprojection RMS px": (0.3, "<="), "projector reprojection RMS px": (0.3, "<="),
    "laser camera reprojection RMS px": (0.3, "<="),
}


def _passes(value: float, target: float, how: str) -> bool:
    return abs(value) <= target if how == "abs<=" else value <= target


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="reference")
    ap.add_argument("--noise", default="shop")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--views", type=int, default=36)
    ap.add_argument("--coded", type=int, default=8)
    ap.add_argument("--laser-views", type=int, default=30)
    ap.add_argument("--robot-noise-mm", type=float, default=0.0)
    ap.add_argument("--robot-noise-deg", type=float, default=0.0)
    ap.add_argument("--sets", type=Path, default=None, help="folder for the set (reused when present)")
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--keep", action="store_true", help="keep the temporary set")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")

    tmp = None
    if args.sets is None:
        tmp = Path(tempfile.mkdtemp(prefix="globallocal-calib-bench-"))
        base = tmp
    else:
        base = args.sets
        base.mkdir(parents=True, exist_ok=True)
    name = f"{args.profile}_{args.noise}_s{args.seed}_v{args.views}c{args.coded}l{args.laser_views}"
    set_dir = base / name
    out = base / f"{name}-calibration"
    times = {}
    try:
        if not (set_dir / "manifest.json").is_file():
            t0 = time.perf_counter()
            cal.simulate_calibration_set(
                set_dir, profile=args.profile, noise=args.noise, seed=args.seed, n_views=args.views,
                n_coded=args.coded, n_laser_views=args.laser_views, robot_noise_mm=args.robot_noise_mm,
                robot_noise_deg=args.robot_noise_deg,
            )
            times["simulate_s"] = time.perf_counter() - t0
        cset = read_calibration_set(set_dir)
        if out.exists():
            shutil.rmtree(out)
        results = {}
        for step in cal.STEPS:
            if step == "laser" and not cset.laser_views:
                continue
            t0 = time.perf_counter()
            results[step] = cal.RUNNERS[step](cset, out)
            times[f"{step}_s"] = time.perf_counter() - t0
        rep = {s: json.loads((out / f"report_{s.replace('-', '_')}.json").read_text()) for s in results}
        fig: dict[str, float] = {}
        tc = rep["cameras"]["truth"]
        for c in ("cam0", "cam1"):
            fig[f"{c} fx error %"] = tc[c]["fx_rel_pct"]
            fig[f"{c} fy error %"] = tc[c]["fy_rel_pct"]
            fig[f"{c} principal point error px"] = float((tc[c]["cx_px"] ** 2 + tc[c]["cy_px"] ** 2) ** 0.5)
        fig["stereo baseline error mm"] = tc["stereo"]["baseline_mm"]
        fig["stereo T error mm"] = tc["stereo"]["T_mm"]
        fig["stereo R error deg"] = tc["stereo"]["R_deg"]
        cams = results["cameras"]
        fig["cam0 reprojection RMS px"] = cams.cam0.rms_px
        fig["cam1 reprojection RMS px"] = cams.cam1.rms_px
        fig["stereo reprojection RMS px"] = cams.stereo.rms_px
        if "projector" in rep:
            tp = rep["projector"]["truth"]
            fig["projector fx error %"] = tp["fx_rel_pct"]
            fig["projector fy error %"] = tp["fy_rel_pct"]
            fig["projector principal point error px"] = float((tp["cx_px"] ** 2 + tp["cy_px"] ** 2) ** 0.5)
            fig["projector Tp error mm"] = tp["Tp_mm"]
            fig["projector Rp error deg"] = tp["Rp_deg"]
            fig["projector reprojection RMS px"] = results["projector"].calibration.intrinsics.rms_px
        if "hand-eye" in rep:
            th = rep["hand-eye"]["truth"]
            best = results["hand-eye"].best.method
            fig["hand-eye translation error mm"] = th[best]["translation_mm"]
            fig["hand-eye rotation error deg"] = th[best]["rotation_deg"]
            for m, e in th.items():
                if m not in (best, "T_base_cam0"):
                    fig[f"hand-eye {m} translation mm"] = e["translation_mm"]
                    fig[f"hand-eye {m} rotation deg"] = e["rotation_deg"]
        if "laser" in rep and rep["laser"]["truth"]:
            tl = rep["laser"]["truth"]
            fig["light plane normal error deg"] = tl["plane"]["normal_deg"]
            fig["light plane C error mm"] = tl["plane"]["C_mm"]
            fig["light plane fit RMS mm"] = results["laser"].plane.rms_mm
            fig["laser camera fx error %"] = tl["camera"]["fx_rel_pct"]
            fig["laser camera principal point error px"] = float(
                (tl["camera"]["cx_px"] ** 2 + tl["camera"]["cy_px"] ** 2) ** 0.5)
            key = "hand_eye_refined" if "hand_eye_refined" in tl else next(k for k in tl if k.startswith("hand_eye"))
            fig["laser hand-eye translation error mm"] = tl[key]["translation_mm"]
            fig["laser hand-eye rotation error deg"] = tl[key]["rotation_deg"]
            fig["laser camera reprojection RMS px"] = results["laser"].camera.rms_px
        print(f"# calibration benchmark: {args.profile} profile, {args.noise} noise, seed {args.seed}, "
              f"{args.views} views ({args.coded} coded), {args.laser_views} laser views")
        print()
        print("| figure | value | target | |")
        print("|---|---|---|---|")
        ok_all = True
        for k, v in fig.items():
            if k in TARGETS:
                t, how = TARGETS[k]
                ok = _passes(v, t, how)
                ok_all &= ok
                print(f"| {k} | {v:+.4f} | {'|x| ' if how == 'abs<=' else ''}<= {t:g} | {'PASS' if ok else 'FAIL'} |")
            else:
                print(f"| {k} | {v:+.4f} | | |")
        print()
        print("times (s, wall clock, 2 shared cores): " + ", ".join(f"{k} {v:.1f}" for k, v in times.items()))
        warnings = {s: r.get("warnings", []) for s, r in rep.items()}
        for s, ws in warnings.items():
            for w in ws:
                print(f"warning ({s}): {w}")
        if args.json:
            write_json_atomic(args.json, {"args": {k: str(v) for k, v in vars(args).items()}, "figures": fig,
                                          "targets": TARGETS, "pass": ok_all, "times_s": times,
                                          "warnings": warnings})
        return 0 if ok_all else 1
    finally:
        if tmp is not None and not args.keep:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
