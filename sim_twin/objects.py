"""Objects for the twin: the paper's ten, modelled from named primitive parts at realistic sizes
and masses, and lab objects loaded from STL/OBJ/PLY meshes (convex-decomposed for collision).

Every object is one free body; its frame has the origin on the table under the object, z up. Part names are what grounding matches instructions against; each object also carries a
default instruction naming a part and a known good top-down grasp (fingertip height, closing
axis yaw, opening) in O, used to check the twin lifts what it should.
"""

from __future__ import annotations

import functools
import math
import pathlib
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import ConvexHull, cKDTree
from scipy.spatial.transform import Rotation

from drivers.errors import InputError

from .asset_cache import cached_pieces, pieces_key

PART_KINDS = ("box", "cylinder", "mesh")
MESH_SUFFIXES = (".stl", ".obj", ".ply")


@dataclass(frozen=True)
class Part:
    """A named piece of an object. Box: half sizes; cylinder: radius and half length along
    ``axis``; mesh: convex pieces (each an ``(vertices, faces)`` pair) in O."""

    name: str
    kind: str
    size: tuple[float, ...] = ()
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    yaw: float = 0.0
    axis: str = "z"
    pieces: tuple = ()
    rgba: tuple[float, float, float, float] = (0.2, 0.45, 0.8, 1.0)

    def __post_init__(self):
        if self.kind not in PART_KINDS:
            raise ValueError(f"part {self.name!r}: kind {self.kind!r} is not one of {PART_KINDS}")
        want = {"box": 3, "cylinder": 2, "mesh": 0}[self.kind]
        if len(self.size) != want or (want and min(self.size) <= 0):
            raise ValueError(f"part {self.name!r}: a {self.kind} needs {want} positive sizes, got {self.size}")
        if self.kind == "mesh" and not self.pieces:
            raise ValueError(f"part {self.name!r}: a mesh part needs at least one convex piece")
        if self.axis not in ("x", "y", "z"):
            raise ValueError(f"part {self.name!r}: axis {self.axis!r} is not x, y or z")

    def volume(self) -> float:
        if self.kind == "box":
            return 8.0 * float(np.prod(self.size))
        if self.kind == "cylinder":
            return math.pi * self.size[0] ** 2 * 2.0 * self.size[1]
        return float(sum(_hull_volume(v, f) for v, f in self.pieces))

    def quat(self) -> np.ndarray:
        """Orientation in O as MuJoCo's (w, x, y, z): the yaw, after laying the cylinder axis."""
        tilt = {"z": Rotation.identity(), "x": Rotation.from_euler("y", math.pi / 2),
                "y": Rotation.from_euler("x", math.pi / 2)}[self.axis]
        x, y, z, w = (Rotation.from_euler("z", self.yaw) * tilt).as_quat()
        return np.array([w, x, y, z])


@dataclass(frozen=True)
class KnownGrasp:
    """A top-down grasp in O that lifts the object: centre, fingertip height, closing yaw, opening."""

    x: float
    y: float
    z: float
    yaw: float
    width: float


@dataclass(frozen=True)
class TwinObject:
    name: str
    parts: tuple[Part, ...]
    mass: float
    instruction: str
    grasp: KnownGrasp
    friction: float = 0.9
    # Annotated parts of a mesh object, for grounding: (name, centre, half extents, yaw) in O.
    part_boxes: tuple = ()
    # Turns about the vertical axis through O that leave the object unchanged, for scoring task
    # grasps: 1 none, n an n-fold symmetry, 0 every turn.
    yaw_symmetry: int = 1

    @property
    def part_names(self) -> tuple[str, ...]:
        if self.part_boxes:
            return tuple(b[0] for b in self.part_boxes)
        return tuple(p.name for p in self.parts)

    def xml(self, x: float, y: float, yaw: float, table_z: float) -> tuple[str, str, str]:
        """``(assets, body, qpos)`` for the scene, with O placed at ``(x, y, yaw)`` on the table."""
        vol = sum(p.volume() for p in self.parts)
        assets, geoms = [], []
        for p in self.parts:
            surface = f'friction="{self.friction} 0.01 0.001" condim="4" rgba="{" ".join(map(str, p.rgba))}"'
            common = f'mass="{self.mass * p.volume() / vol:.6f}" {surface}'
            q = " ".join(f"{v:.9f}" for v in p.quat())
            pos = " ".join(f"{v:.5f}" for v in p.pos)
            if p.kind == "mesh":
                for k, (v, f) in enumerate(p.pieces):
                    mesh = f"{self.name}/{p.name}/{k}"
                    assets.append(f'<mesh name="{mesh}" vertex="{" ".join(f"{c:.6f}" for c in np.ravel(v))}" '
                                  f'face="{" ".join(str(int(i)) for i in np.ravel(f))}"/>')
                    geoms.append(f'<geom name="{mesh}" type="mesh" mesh="{mesh}" '
                                 f'mass="{self.mass * _hull_volume(v, f) / vol:.6f}" {surface}/>')
                continue
            size = " ".join(f"{v:.5f}" for v in p.size)
            geoms.append(f'<geom name="{self.name}/{p.name}" type="{p.kind}" size="{size}" pos="{pos}" '
                         f'quat="{q}" {common}/>')
        z = table_z + 0.0005
        quat = f"{math.cos(yaw / 2):.9f} 0 0 {math.sin(yaw / 2):.9f}"
        body = (f'<body name="{self.name}" pos="{x:.5f} {y:.5f} {z:.5f}" quat="{quat}">'
                f'<freejoint name="{self.name}"/>{"".join(geoms)}</body>')
        return "".join(assets), body, f"{x:.5f} {y:.5f} {z:.5f} {quat}"



def _hull_volume(v, f) -> float:
    """Volume of a convex piece (scipy's Qhull: trimesh's hull repair wants networkx)."""
    return float(ConvexHull(np.asarray(v, float)).volume)


def _box(name, hx, hy, hz, x=0.0, y=0.0, z=None, yaw=0.0, rgba=(0.2, 0.45, 0.8, 1.0)) -> Part:
    return Part(name, "box", (hx, hy, hz), (x, y, hz if z is None else z), yaw, rgba=rgba)


def _cyl(name, r, h, x=0.0, y=0.0, z=None, axis="z", rgba=(0.2, 0.45, 0.8, 1.0)) -> Part:
    zc = (h if axis == "z" else r) if z is None else z
    return Part(name, "cylinder", (r, h), (x, y, zc), axis=axis, rgba=rgba)


def _torus_part() -> Part:
    mesh = trimesh.creation.torus(0.048, 0.016, major_sections=48, minor_sections=16)
    mesh.apply_translation([0, 0, 0.016])
    return Part("ring", "mesh", pieces=_decompose(mesh, "torus"), rgba=(0.85, 0.55, 0.2, 1.0))


def _decompose(mesh: trimesh.Trimesh, label: str, max_hulls: int = 16) -> tuple:
    """Convex pieces for collision (V-HACD through trimesh; vhacdx is a dependency), kept
    between runs (``asset_cache``)."""
    key = pieces_key(mesh.vertices, mesh.faces, max_hulls=max_hulls, resolution=40000)
    return cached_pieces(key, lambda: _vhacd(mesh, label, max_hulls))


def _vhacd(mesh: trimesh.Trimesh, label: str, max_hulls: int) -> tuple:
    try:
        parts = trimesh.decomposition.convex_decomposition(mesh, maxConvexHulls=max_hulls, resolution=40000)
    except Exception as e:  # the backend is missing or failed on this mesh
        raise InputError(f"{label}: convex decomposition failed ({e}); is vhacdx installed?") from e
    parts = parts if isinstance(parts, list) else [parts]
    out = []
    for p in parts:
        v, f = (p["vertices"], p["faces"]) if isinstance(p, dict) else (p.vertices, p.faces)
        v = np.asarray(v, float)
        if len(v) < 4 or np.linalg.matrix_rank(v - v.mean(axis=0), tol=1e-6) < 3:
            continue  # a flat sliver V-HACD sometimes leaves: no volume, and MuJoCo refuses it
        out.append((v, np.asarray(f, int)))
    if not out:
        raise InputError(f"{label}: convex decomposition left no solid piece")
    return tuple(out)


PI2 = math.pi / 2
RED, GREY, DARK, YELLOW = (0.8, 0.2, 0.2, 1), (0.6, 0.6, 0.62, 1), (0.15, 0.15, 0.18, 1), (0.9, 0.75, 0.2, 1)


@functools.cache
def _torus() -> TwinObject:
    """Built only when asked for: its convex decomposition takes about a second (once: it is
    kept between runs)."""
    return TwinObject("torus", (_torus_part(),), 0.12, "grasp the torus by the ring",
                      KnownGrasp(0.048, 0.0, 0.008, 0.0, 0.07), yaw_symmetry=0)


@functools.cache
def _primitive_objects() -> dict[str, TwinObject]:
    objs = [
        TwinObject("airplane", (
            _box("fuselage", 0.085, 0.014, 0.014),
            _box("wings", 0.025, 0.085, 0.003, x=0.01, z=0.022, rgba=GREY),
            _box("tail", 0.012, 0.03, 0.003, x=-0.075, z=0.024, rgba=GREY),
            _box("fin", 0.012, 0.003, 0.014, x=-0.075, z=0.04, rgba=RED),
        ), 0.12, "grasp the airplane by the fuselage", KnownGrasp(0.06, 0.0, 0.006, PI2, 0.07)),
        TwinObject("binoculars", (
            _cyl("left barrel", 0.028, 0.055, y=0.033, axis="x", rgba=DARK),
            _cyl("right barrel", 0.028, 0.055, y=-0.033, axis="x", rgba=DARK),
            _box("bridge", 0.02, 0.012, 0.008, z=0.046, rgba=GREY),
        ), 0.45, "grasp the binoculars by the left barrel", KnownGrasp(0.0, 0.033, 0.02, 0.0, 0.13)),
        TwinObject("cube", (_box("body", 0.025, 0.025, 0.025, rgba=RED),), 0.1,
                   "grasp the cube by the body", KnownGrasp(0.0, 0.0, 0.012, 0.0, 0.085), yaw_symmetry=4),
        TwinObject("game-controller", (
            _box("body", 0.05, 0.028, 0.015, rgba=DARK),
            _box("left grip", 0.016, 0.02, 0.013, x=0.04, y=-0.035, rgba=DARK),
            _box("right grip", 0.016, 0.02, 0.013, x=-0.04, y=-0.035, rgba=DARK),
        ), 0.2, "grasp the game controller by the body", KnownGrasp(0.0, 0.0, 0.008, PI2, 0.09)),
        TwinObject("hammer", (
            _box("handle", 0.11, 0.0125, 0.0125, x=-0.03, rgba=YELLOW),
            _box("head", 0.016, 0.05, 0.016, x=0.095, rgba=GREY),
        ), 0.45, "grasp the hammer by the handle", KnownGrasp(-0.02, 0.0, 0.006, PI2, 0.065)),
        TwinObject("mouse", (
            _box("body", 0.05, 0.03, 0.016, rgba=GREY),
            _box("buttons", 0.018, 0.028, 0.004, x=0.03, z=0.034, rgba=DARK),
        ), 0.1, "grasp the mouse by the body", KnownGrasp(-0.01, 0.0, 0.01, PI2, 0.1)),
        TwinObject("phone", (_box("body", 0.0735, 0.036, 0.0045, rgba=DARK),), 0.18,
                   "grasp the phone by the body", KnownGrasp(0.0, 0.0, 0.003, PI2, 0.1), yaw_symmetry=2),
        TwinObject("stapler", (
            _box("base", 0.08, 0.019, 0.008, rgba=DARK),
            _box("arm", 0.075, 0.017, 0.01, x=0.003, z=0.026, rgba=RED),
        ), 0.3, "grasp the stapler by the arm", KnownGrasp(0.0, 0.0, 0.02, PI2, 0.075)),
        TwinObject("train", (
            _box("body", 0.07, 0.025, 0.02, rgba=RED),
            _box("cabin", 0.02, 0.025, 0.015, x=-0.05, z=0.055, rgba=RED),
            _cyl("chimney", 0.008, 0.01, x=0.045, z=0.05, rgba=DARK),
        ), 0.3, "grasp the train by the body", KnownGrasp(0.01, 0.0, 0.012, PI2, 0.09)),
    ]
    return {o.name: o for o in objs}


OBJECT_NAMES = ("airplane", "binoculars", "cube", "game-controller", "hammer", "mouse", "phone", "stapler",
                "torus", "train")


def get_object(name: str) -> TwinObject:
    """One of the paper's ten objects."""
    if name not in OBJECT_NAMES:
        raise InputError(f"object: unknown object {name!r}; choose one of {', '.join(OBJECT_NAMES)}"
                         f"{lab_object_hint(name, pathlib.Path('objects'), mesh=True)}")
    return _torus() if name == "torus" else _primitive_objects()[name]


def load_part_annotation(path: pathlib.Path, scale: float, shift: np.ndarray) -> tuple[tuple, dict]:
    """Parts from ``<mesh>.parts.toml`` beside a mesh: ``[[part]]`` tables with ``name``,
    ``centre`` and ``half_extents`` (in the mesh file's own coordinates and units) and an
    optional ``yaw`` (rad). They are scaled and shifted with the mesh. Optional top-level
    ``mass_kg`` and ``instruction`` are returned as the second value."""
    import tomllib

    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"{path}: not valid TOML ({e})") from e
    extra = {}
    if "mass_kg" in data:
        if not (isinstance(data["mass_kg"], (int, float)) and data["mass_kg"] > 0):
            raise InputError(f"{path}: field 'mass_kg' must be a positive number (kg)")
        extra["mass_kg"] = float(data["mass_kg"])
    if "instruction" in data:
        if not (isinstance(data["instruction"], str) and data["instruction"].strip()):
            raise InputError(f"{path}: field 'instruction' must be a non-empty string")
        extra["instruction"] = data["instruction"].strip()
    parts = data.get("part")
    if not isinstance(parts, list) or not parts:
        raise InputError(f"{path}: needs at least one [[part]] table")
    out = []
    for k, p in enumerate(parts):
        where = f"{path}: part {k + 1}"
        name = p.get("name")
        if not isinstance(name, str) or not name.strip():
            raise InputError(f"{where}: field 'name' must be a non-empty string")
        vec = {}
        for field_name in ("centre", "half_extents"):
            v = p.get(field_name)
            if not (isinstance(v, list) and len(v) == 3 and all(isinstance(x, (int, float)) for x in v)):
                raise InputError(f"{where} ({name}): field '{field_name}' must be three numbers")
            vec[field_name] = np.asarray(v, float) * scale
        if np.any(vec["half_extents"] <= 0):
            raise InputError(f"{where} ({name}): field 'half_extents' must be positive")
        yaw = p.get("yaw", 0.0)
        if not isinstance(yaw, (int, float)):
            raise InputError(f"{where} ({name}): field 'yaw' must be a number (rad)")
        out.append((name.strip(), tuple(vec["centre"] + shift), tuple(vec["half_extents"]), float(yaw)))
    return tuple(out), extra


DEFAULT_MESH_MASS = 0.2  # kg, without --mesh-mass or a mass_kg in the parts file
MESH_SIZE_M = (0.01, 0.40)  # plausible for a table object the 2F-140 can grasp


def _scale_hint(size: float, scale: float) -> str:
    """The --mesh-scale that would bring the size into range, among the usual unit mix-ups."""
    for factor, unit in ((0.001, "mm"), (0.01, "cm"), (1000.0, "m but scaled as mm"), (100.0, "m but scaled as cm")):
        if MESH_SIZE_M[0] <= size * factor <= MESH_SIZE_M[1]:
            return f"if the file is in {unit}, try --mesh-scale {scale * factor:g}"
    return "check the file's units and --mesh-scale"


SYMMETRY_FOLDS = (8, 6, 5, 4, 3, 2)  # n-fold turns looked for, most first
SYMMETRY_TOL = 0.0015  # m: a turned surface sample must lie this close to the surface


def mesh_yaw_symmetry(mesh: trimesh.Trimesh, tol: float = SYMMETRY_TOL, seed: int = 0) -> int:
    """The turns about the vertical axis through O that leave the mesh as it is: 0 for every
    turn, n for an n-fold symmetry, 1 for none. A turn counts when 99 % of surface samples,
    turned, lie within ``tol`` of the surface (a dense sample of it)."""
    rng = np.random.default_rng(seed)
    dense, _ = trimesh.sample.sample_surface_even(mesh, 40000, seed=rng)
    probe, _ = trimesh.sample.sample_surface(mesh, 3000, seed=rng)
    tree = cKDTree(dense)
    spacing = float(np.sqrt(mesh.area / len(dense)))

    def keeps(angle: float) -> bool:
        c, s = math.cos(angle), math.sin(angle)
        turned = probe @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        d, _ = tree.query(turned)
        return float(np.quantile(d, 0.99)) <= tol + spacing

    if all(keeps(a) for a in (0.37, 1.13, 2.0, math.pi)):
        return 0
    for n in SYMMETRY_FOLDS:
        if all(keeps(2 * math.pi * k / n) for k in range(1, n)):
            return n
    return 1


def lab_object_hint(name: str, directory: pathlib.Path, *, mesh: bool = False) -> str:
    """What to run when ``name`` is one of the lab-like mesh set, which is written, not built in."""
    from sim_twin.lab_objects import LAB_OBJECT_NAMES

    if name not in LAB_OBJECT_NAMES:
        return ""
    use = f", then --object-mesh {directory / (name + '.stl')}" if mesh else ""
    return f" ({name} is one of the lab-like mesh objects: `dagrd objects --out {directory}` writes them{use})"


def object_from_mesh(path, *, mass: float | None = None, scale: float = 1.0, name: str | None = None,
                     instruction: str | None = None) -> TwinObject:
    """A lab object from an STL/OBJ/PLY mesh: scaled, set on the table with O at its footprint
    centroid, convex-decomposed for collision, its symmetry about O's vertical axis found from
    the mesh (for scoring task grasps modulo it). Its parts, and optionally its mass and
    instruction, come from ``<mesh>.parts.toml`` when that file exists (else one part,
    ``body``, and 0.2 kg). Built once per file version and arguments."""
    path = pathlib.Path(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise InputError(f"{path}: not a mesh file (expected one of {', '.join(MESH_SUFFIXES)})")
    if not path.is_file():
        raise InputError(f"{path}: no such mesh file{lab_object_hint(path.stem, path.parent)}")
    if not ((mass is None or mass > 0) and scale > 0):
        raise InputError(f"{path}: mass and scale must be positive (got mass={mass}, scale={scale})")
    annotation = path.with_name(path.stem + ".parts.toml")
    stamp = tuple((p.stat().st_mtime_ns, p.stat().st_size) if p.exists() else None for p in (path, annotation))
    return _object_from_mesh(str(path.resolve()), stamp, mass, scale, name, instruction)


@functools.lru_cache(maxsize=16)
def _object_from_mesh(path: str, _stamp, mass, scale, name, instruction) -> TwinObject:
    path = pathlib.Path(path)
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as e:
        raise InputError(f"{path}: cannot read the mesh ({e})") from e
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise InputError(f"{path}: the file holds no triangles")
    mesh = mesh.copy()
    mesh.apply_scale(scale)
    lo, hi = mesh.bounds
    size = float(np.max(hi - lo))
    if not MESH_SIZE_M[0] <= size <= MESH_SIZE_M[1]:
        raise InputError(f"{path}: {size:.4g} m across after scale {scale}: a table object is "
                         f"{MESH_SIZE_M[0] * 100:.0f}-{MESH_SIZE_M[1] * 100:.0f} cm across; "
                         f"{_scale_hint(size, scale)}")
    foot = mesh.vertices[mesh.vertices[:, 2] < lo[2] + 0.25 * (hi[2] - lo[2])][:, :2].mean(axis=0)
    shift = np.array([-foot[0], -foot[1], -lo[2]])
    mesh.apply_translation(shift)
    label = name or path.stem
    annotation = path.with_name(path.stem + ".parts.toml")
    boxes, extra = load_part_annotation(annotation, scale, shift) if annotation.exists() else ((), {})
    part = Part("body", "mesh", pieces=_decompose(mesh, str(path)))
    width = float(min(mesh.extents[0], mesh.extents[1]))
    yaw = 0.0 if mesh.extents[0] <= mesh.extents[1] else PI2
    grasp = KnownGrasp(0.0, 0.0, min(0.01, 0.4 * float(mesh.extents[2])), yaw, min(width + 0.03, 0.14))
    default = extra.get("instruction", f"grasp the {label} by the {boxes[0][0] if boxes else 'body'}")
    return TwinObject(label, (part,), mass or extra.get("mass_kg", DEFAULT_MESH_MASS), instruction or default,
                      grasp, part_boxes=boxes, yaw_symmetry=mesh_yaw_symmetry(mesh))
