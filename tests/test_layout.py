"""Project rules that can be checked mechanically."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STAGES = ("structured_light", "pointcloud", "pose")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text())
    mods = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            mods |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            mods.add(node.module.split(".")[0])
    return mods


def test_stage_packages_do_not_import_app_layers():
    for pkg in STAGES:
        for f in (ROOT / pkg).rglob("*.py"):
            bad = _imports(f) & {"globallocal", "web_viewer"}
            assert not bad, f"{f.relative_to(ROOT)} imports {bad}"


def test_no_print_or_sys_exit_in_library_code():
    for pkg in (*STAGES, "globallocal", "web_viewer"):
        for f in (ROOT / pkg).rglob("*.py"):
            tree = ast.parse(f.read_text())
            for node in ast.walk(tree):
                if isinstance(node, ast.Call):
                    fn = node.func
                    if isinstance(fn, ast.Name) and fn.id == "print":
                        raise AssertionError(f"print() in {f.relative_to(ROOT)}:{node.lineno}")
                    if isinstance(fn, ast.Attribute) and fn.attr == "exit" and getattr(fn.value, "id", "") == "sys":
                        raise AssertionError(f"sys.exit in {f.relative_to(ROOT)}:{node.lineno}")


def test_ruff_is_clean():
    res = subprocess.run([sys.executable, "-m", "ruff", "check", str(ROOT)], capture_output=True, text=True)
    assert res.returncode == 0, res.stdout + res.stderr
