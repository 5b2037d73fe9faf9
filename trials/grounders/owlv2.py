"""An open-vocabulary grounder, as the paper grounds parts with a vision-language model: the
instruction's part phrase ("grasp the mug by the handle" -> "mug handle") becomes a box on
each colour image through OWLv2 or OWL-ViT (``transformers``' zero-shot object detection), and
the segmented points seen inside the best-scoring box are the part.

Optional: ``pip install '.[vlm]'`` brings torch and transformers. Weights are never
downloaded at run time: they load from ``--grounder-model DIR`` (a ``save_pretrained``
directory) or from the local Hugging Face cache.
"""

from __future__ import annotations

import re

import numpy as np

from dagrd.grounding import GroundedRegion, Grounder
from dagrd.perception import Segmentation
from drivers.errors import InputError

DEFAULT_MODEL = "google/owlv2-base-patch16-ensemble"


def part_phrase(instruction: str) -> tuple[str, str]:
    """``(part, query)`` from "grasp the OBJECT by the PART": the part's name and the text
    the detector is asked for ("OBJECT PART"); an instruction without "by" is queried whole."""
    m = re.search(r"grasp\s+(?:the\s+|a\s+|an\s+)?(.+?)\s+by\s+(?:the\s+|its\s+)?(.+?)\s*[.!]?$",
                  instruction.strip(), re.IGNORECASE)
    if not m:
        text = instruction.strip().rstrip(".!")
        return text, text
    obj, part = m.group(1), m.group(2)
    return part, f"{obj} {part}"


def load_detector(model: str | None):
    """Processor and model from a directory or the local cache, or a clear error naming what is
    missing (the extra, or the weights)."""
    import importlib.util

    missing = [m for m in ("torch", "transformers") if importlib.util.find_spec(m) is None]
    if missing:
        raise InputError(f"--grounder owlv2: needs the optional extra: pip install '.[vlm]' "
                         f"({' and '.join(missing)} not installed)")
    from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor

    name = model or DEFAULT_MODEL
    try:
        processor = AutoProcessor.from_pretrained(name, local_files_only=True)
        detector = AutoModelForZeroShotObjectDetection.from_pretrained(name, local_files_only=True)
    except (OSError, ValueError) as e:
        raise InputError(f"--grounder owlv2: no weights for {name!r} in that directory or the local model cache "
                         f"(nothing is downloaded at run time); on a machine with network run "
                         f"`huggingface-cli download {DEFAULT_MODEL}`, or pass --grounder-model DIR ({e})") from e
    detector.eval()
    return processor, detector


class OwlV2Grounder(Grounder):
    """Grounds the instruction's part phrase on the capture's colour images."""

    needs_frames = True

    def __init__(self, model: str | None = None, *, threshold: float = 0.1, processor=None, detector=None):
        if processor is None or detector is None:
            processor, detector = load_detector(model)
        self.processor, self.detector, self.threshold = processor, detector, threshold
        self.model = model or DEFAULT_MODEL
        self.last_boxes: list[dict] = []  # per camera: the best box and its score, for the log

    def detect(self, image: np.ndarray, query: str) -> tuple[float, tuple[int, int, int, int]] | None:
        """The best box for ``query`` on one RGB image, in pixels, with its score (None if no box)."""
        import torch

        inputs = self.processor(text=[[query]], images=image, return_tensors="pt")
        with torch.no_grad():
            out = self.detector(**inputs)
        h, w = image.shape[:2]
        size = max(h, w)  # OWLv2 pads the image to a square; boxes come back in that square
        # transformers >= 4.47 names it post_process_grounded_object_detection on the processor;
        # the image processor's post_process_object_detection is the same in 4.x and 5.x.
        post = getattr(self.processor, "image_processor", self.processor)
        res = post.post_process_object_detection(out, threshold=0.0, target_sizes=torch.tensor([[size, size]]))[0]
        if len(res["scores"]) == 0:
            return None
        k = int(torch.argmax(res["scores"]))
        x0, y0, x1, y1 = (float(v) for v in res["boxes"][k])
        box = (int(np.clip(np.floor(x0), 0, w - 1)), int(np.clip(np.floor(y0), 0, h - 1)),
               int(np.clip(np.ceil(x1), 0, w - 1)), int(np.clip(np.ceil(y1), 0, h - 1)))
        return float(res["scores"][k]), box

    def ground(self, instruction: str, seg: Segmentation, frames=None) -> GroundedRegion:
        if frames is None:
            raise InputError("grounder owlv2: needs the capture's colour images")
        part, query = part_phrase(instruction)
        best = None
        self.last_boxes = []
        for k, f in enumerate(frames):
            found = self.detect(np.asarray(f.color), query)
            if found is None:
                continue
            score, box = found
            self.last_boxes.append({"camera": k, "box": list(box), "score": round(score, 4)})
            if best is None or score > best[0]:
                best = (score, k, box)
        if best is None or best[0] < self.threshold:
            got = "no box" if best is None else f"best score {best[0]:.3f} (camera {best[1]})"
            raise InputError(f"grounding: {self.model} found no {query!r} above score {self.threshold}: {got}")
        score, k, (u0, v0, u1, v1) = best
        v, u = seg.pixels[:, 0], seg.pixels[:, 1]
        mask = (seg.frame_index == k) & (u >= u0) & (u <= u1) & (v >= v0) & (v <= v1)
        if not mask.any():
            raise InputError(f"grounding: {self.model}'s box for {query!r} on camera {k} ({u0},{v0},{u1},{v1}, "
                             f"score {score:.3f}) covers none of the object's segmented points")
        return GroundedRegion(part, mask)
