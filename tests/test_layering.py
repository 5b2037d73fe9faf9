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
    "benchmarks": {"benchmarks", "trials", "dagrd", "drivers", "sim_twin", "calibration"},
}
# Inside trials/: each subpackage and what of trials it may import. limits.py is the floor
# (the motion limits); the CLI sits on top of everything.
TRIALS = {
    "limits": set(),
    "grounders": set(),
    "results": {"results"},
    "view": {"view", "results", "limits"},
    "episodes": {"episodes", "results", "grounders", "view", "limits"},
    "lab": {"lab", "episodes", "results", "view", "grounders", "limits"},
    "cli": {"cli", "lab", "episodes", "results", "view", "grounders", "limits"},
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


def trials_imports(path: pathlib.Path) -> set[str]:
    """The trials subpackages (or trials/limits.py) a file imports."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        names = []
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path.relative_to(ROOT)}: a relative import; trials/ imports by full name"
            names = [node.module or ""]
        out |= {n.split(".")[1] for n in names if n.startswith("trials.") and n.count(".") >= 1}
    return out


@pytest.mark.parametrize("sub", sorted(TRIALS))
def test_trials_subpackages_import_only_down(sub):
    paths = [ROOT / "trials" / "limits.py"] if sub == "limits" else list((ROOT / "trials" / sub).rglob("*.py"))
    assert paths
    for path in paths:
        bad = trials_imports(path) - TRIALS[sub] - {sub}
        assert not bad, f"{path.relative_to(ROOT)} imports trials.{sorted(bad)}"


def test_trials_holds_only_its_subpackages_and_floor():
    loose = {p.name for p in (ROOT / "trials").glob("*.py")} - {"__init__.py", "limits.py"}
    assert not loose, f"trials/ has modules outside its subpackages: {sorted(loose)}"
    assert {p.name for p in (ROOT / "trials").iterdir() if p.is_dir() and p.name != "__pycache__"} == set(TRIALS) - {"limits"}


MAX_FILE, MAX_FUNCTION = 400, 80
WHY = "# long:"  # the one-line reason a file, or a function (the line above its def), may be longer


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_files_and_functions_stay_short_or_say_why(package):
    for path in (ROOT / package).rglob("*.py"):
        lines = path.read_text().splitlines()
        where = path.relative_to(ROOT)
        if len(lines) > MAX_FILE:
            assert any(line.startswith(WHY) for line in lines[:20]), \
                f"{where}: {len(lines)} lines (> {MAX_FILE}) and no '{WHY} reason' in its first lines"
        for node in ast.walk(ast.parse("\n".join(lines))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                first = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                if n > MAX_FUNCTION:
                    assert lines[first - 2].strip().startswith(WHY), \
                        f"{where}:{node.lineno} {node.name}: {n} lines (> {MAX_FUNCTION}) and no '{WHY} reason' above it"
