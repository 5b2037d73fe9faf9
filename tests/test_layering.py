"""The packages import only along the arrows of DESIGN.md."""

import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
ALLOWED = {
    "dagrd": {"dagrd"},
    "drivers": {"drivers"},
    "sim_twin": {"sim_twin", "drivers"},
    "calibration": {"calibration", "drivers"},
    "trials": {"trials", "dagrd", "drivers", "sim_twin", "calibration"},
}


def imported_packages(path: pathlib.Path) -> set[str]:
    tree = ast.parse(path.read_text())
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out & set(ALLOWED)


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_imports_follow_the_layers(package):
    for path in (ROOT / package).rglob("*.py"):
        bad = imported_packages(path) - ALLOWED[package]
        assert not bad, f"{path.relative_to(ROOT)} imports {sorted(bad)}"


def test_the_method_imports_no_device_library():
    for path in (ROOT / "dagrd").rglob("*.py"):
        text = path.read_text()
        for lib in ("mujoco", "serial", "rtde", "pyrealsense2", "cv2", "pymodbus"):
            assert f"import {lib}" not in text and f"from {lib}" not in text, f"{path.name} imports {lib}"
