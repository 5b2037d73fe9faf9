"""``dagrd capture``: one capture written out for a person to read part boxes from: each camera's
colour PNG and depth (``.npy``, metres), the fused segmented cloud (PLY), and an overlay PNG per
camera (a labelled pixel grid, the segmented object tinted, its bounding box), then the
``dagrd trial ... --part-box`` line to fill in."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dagrd.perception import segment_object

GRID_PX = 20  # a grid line every 20 px, labelled every 40


def overlay(color: np.ndarray, pixels: np.ndarray) -> tuple[np.ndarray, tuple[int, int, int, int] | None]:
    """The colour image with the segmented pixels tinted, a labelled grid and the pixels'
    bounding box ``(u0, v0, u1, v1)`` (None if the object is not seen in this camera)."""
    import cv2

    img = cv2.cvtColor(np.ascontiguousarray(color), cv2.COLOR_RGB2BGR)
    h, w = img.shape[:2]
    scale = max(1, 640 // w)  # small twin images are drawn larger so the labels stay legible
    if len(pixels):
        tint = img.copy()
        tint[pixels[:, 0], pixels[:, 1]] = (255, 0, 255)  # magenta: no object or table is that colour
        img = cv2.addWeighted(tint, 0.55, img, 0.45, 0)
    img = cv2.resize(img, (w * scale, h * scale), interpolation=cv2.INTER_NEAREST)
    for u in range(0, w, GRID_PX):
        cv2.line(img, (u * scale, 0), (u * scale, h * scale), (90, 90, 90), 1)
        if u % (2 * GRID_PX) == 0:
            cv2.putText(img, str(u), (u * scale + 2, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1)
    for v in range(0, h, GRID_PX):
        cv2.line(img, (0, v * scale), (w * scale, v * scale), (90, 90, 90), 1)
        if v % (2 * GRID_PX) == 0 and v:
            cv2.putText(img, str(v), (2, v * scale - 2), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1)
    box = None
    if len(pixels):
        v0, u0 = pixels.min(axis=0)
        v1, u1 = pixels.max(axis=0)
        box = (int(u0), int(v0), int(u1), int(v1))
        cv2.rectangle(img, (box[0] * scale, box[1] * scale), ((box[2] + 1) * scale, (box[3] + 1) * scale),
                      (0, 255, 0), 1)
        cv2.putText(img, f"object {box[0]},{box[1]},{box[2]},{box[3]}", (box[0] * scale, max(24, box[1] * scale - 4)),
                    cv2.FONT_HERSHEY_SIMPLEX, 0.4, (0, 255, 0), 1)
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
    info = {"points": int(len(seg.points)), "table_height_m": float(seg.table.offset / seg.table.normal[2]),
            "cameras": cams}
    (out / "capture.json").write_text(json.dumps(info, indent=2) + "\n")
    return info


def part_box_hint(info: dict, trial_args: str) -> str:
    """The trial command with a --part-box to fill in, seeded with the object's box in the camera
    that sees most of it (a part is a smaller box inside it, read off the overlay)."""
    best = max(info["cameras"], key=lambda c: c["object_pixels"])
    box = best["object_box"]
    where = "U0,V0,U1,V1" if box is None else ",".join(str(v) for v in box)
    return f"dagrd trial {trial_args} --part-box PART:{best['camera']}:{where}"
