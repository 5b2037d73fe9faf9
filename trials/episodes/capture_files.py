"""``dagrd capture``: one capture written out for a person to read part boxes from: each camera's
colour PNG and depth (``.npy``, metres), the fused segmented cloud (PLY), and an overlay PNG per
camera (a labelled pixel grid, the segmented object shaded and outlined, its bounding box), then
a ``dagrd trial ... --part-box`` line that runs as printed."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dagrd.perception import segment_object

GRID_PX = 20  # a grid line every 20 px, labelled every 40


def _label(img: np.ndarray, text: str, org: tuple[int, int], colour, scale: float = 0.45) -> None:
    """Text on a dark box, legible on any background."""
    import cv2

    (tw, th), base = cv2.getTextSize(text, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    x, y = org
    cv2.rectangle(img, (x - 1, y - th - 2), (x + tw + 1, y + base), (0, 0, 0), -1)
    cv2.putText(img, text, (x, y), cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def overlay(color: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, tuple[int, int, int, int] | None]:
    """The colour image with the segmented object lightly shaded and outlined (its parts, a
    mug's thin handle too, stay visible under it), a labelled pixel grid and the object's bounding
    box ``(u0, v0, u1, v1)`` (None if the object is not seen in this camera)."""
    import cv2

    img = cv2.cvtColor(np.ascontiguousarray(color), cv2.COLOR_RGB2BGR)
    h, w = img.shape[:2]
    scale = max(1, 640 // w)  # small twin images are drawn larger so the labels stay legible
    mask = np.zeros((h, w), np.uint8)
    if len(pixels):
        mask[pixels[:, 0], pixels[:, 1]] = 255
        tint = img.copy()
        tint[mask > 0] = (255, 0, 255)  # magenta: no object or table is that colour
        img = cv2.addWeighted(tint, 0.25, img, 0.75, 0)
    img = cv2.resize(img, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    if len(pixels):
        big = cv2.resize(mask, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
        contours, _ = cv2.findContours(big, cv2.RETR_LIST, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(img, contours, -1, (255, 0, 255), 1)
    for u in range(0, w, GRID_PX):
        cv2.line(img, (u * scale, 0), (u * scale, h * scale), (90, 90, 90), 1)
        if u % (2 * GRID_PX) == 0:
            _label(img, str(u), (u * scale + 2, 12), (255, 255, 255), 0.4)
    for v in range(0, h, GRID_PX):
        cv2.line(img, (0, v * scale), (w * scale, v * scale), (90, 90, 90), 1)
        if v % (2 * GRID_PX) == 0 and v:
            _label(img, str(v), (2, v * scale - 2), (255, 255, 255), 0.4)
    box = None
    if len(pixels):
        v0, u0 = pixels.min(axis=0)
        v1, u1 = pixels.max(axis=0)
        box = (int(u0), int(v0), int(u1), int(v1))
        cv2.rectangle(img, (box[0] * scale, box[1] * scale), ((box[2] + 1) * scale, (box[3] + 1) * scale),
                      (0, 255, 0), 1)
        _label(img, f"object {box[0]},{box[1]},{box[2]},{box[3]}", (box[0] * scale, max(28, box[1] * scale - 6)),
               (0, 255, 0), 0.5)
    return img, box


def write_capture(frames, workspace, out: Path, *, seed: int = 0) -> dict:
    """Write the capture's files into ``out``; returns what was written and each camera's box."""
    import cv2
    import trimesh

    seg = segment_object(frames, workspace, np.random.default_rng(seed))
    out.mkdir(parents=True, exist_ok=True)
    cams = []
    for k, f in enumerate(frames):
        cv2.imwrite(str(out / f"camera{k}-color.png"), cv2.cvtColor(np.ascontiguousarray(f.color), cv2.COLOR_RGB2BGR))
        np.save(out / f"camera{k}-depth.npy", np.asarray(f.depth_m, np.float32))
        img, box = overlay(f.color, seg.pixels[seg.frame_index == k])
        cv2.imwrite(str(out / f"camera{k}-overlay.png"), img)
        cams.append({"camera": k, "size": list(f.depth_m.shape[::-1]), "K": np.asarray(f.K).round(4).tolist(),
                     "T_world_camera": np.asarray(f.T_world_camera).round(5).tolist(), "object_box": box,
                     "object_pixels": int((seg.frame_index == k).sum())})
    trimesh.PointCloud(seg.points).export(out / "cloud.ply")
    n, (x, y) = seg.table.normal, seg.points[:, :2].mean(axis=0)
    # The cameras' table plane where the object stands, and its tilt: a registration error shows there.
    info = {"points": int(len(seg.points)), "table_height_m": float((seg.table.offset - n[0] * x - n[1] * y) / n[2]),
            "table_tilt_deg": float(np.degrees(np.arccos(min(1.0, abs(n[2]))))), "cameras": cams}
    (out / "capture.json").write_text(json.dumps(info, indent=2) + "\n")
    return info


def best_camera(info: dict) -> dict:
    """The camera that sees most of the object."""
    return max(info["cameras"], key=lambda c: c["object_pixels"])


def part_box_hint(info: dict, trial_args: str, part: str) -> str:
    """The trial command, runnable as printed: a --part-box named ``part`` on the camera that
    sees most of the object, the object's whole box there (narrow it to the part, read off that
    camera's overlay). The box's name is the part the trial grasps by."""
    best = best_camera(info)
    box = best["object_box"]
    where = "U0,V0,U1,V1" if box is None else ",".join(str(v) for v in box)
    return f"dagrd trial {trial_args} --part-box {part}:{best['camera']}:{where}"
