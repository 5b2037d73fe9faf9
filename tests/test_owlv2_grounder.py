"""The open-vocabulary grounder's adapter, on a tiny randomly initialised OWLv2 built from its
config in the test (nothing is downloaded). Its errors without the extra or without weights
are tested everywhere; the model runs only where the `.[vlm]` extra is installed."""

import importlib.util
import json

import numpy as np
import pytest

from trials.cli import main
from trials.grounders.owlv2 import OwlV2Grounder, load_detector, part_phrase


def test_the_part_phrase_comes_from_the_instruction():
    assert part_phrase("grasp the mug by the handle") == ("handle", "mug handle")
    assert part_phrase("Grasp the spray-bottle by its trigger.") == ("trigger", "spray-bottle trigger")
    assert part_phrase("the red block") == ("the red block", "the red block")


def test_without_the_extra_the_error_says_how_to_install_it(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "torch" else real(name, *a))
    with pytest.raises(ValueError, match=r"pip install '\.\[vlm\]' \(torch( and transformers)? not installed\)"):
        load_detector(None)


def test_a_trial_without_weights_is_refused_before_anything_is_written(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(["trial", "--backend", "sim", "--object", "hammer", "--grounder", "owlv2",
                 "--grounder-model", str(tmp_path / "no-such-model"), "--episodes", "1", "--out", str(out)])
    assert code == 2 and not out.exists()
    err = capsys.readouterr().err
    assert "--grounder owlv2" in err and ("pip install '.[vlm]'" in err or "no weights" in err)


@pytest.fixture(scope="module")
def tiny_owlv2(tmp_path_factory):
    """A 1-layer OWLv2 with random weights and a 40-token CLIP vocabulary, saved as a model
    directory the way `save_pretrained` leaves a downloaded one."""
    pytest.importorskip("torch")
    tr = pytest.importorskip("transformers")
    d = tmp_path_factory.mktemp("tiny-owlv2")
    letters = [chr(c) for c in range(ord("a"), ord("z") + 1)]
    vocab = {"-": 0, "<|startoftext|>": 1, "<|endoftext|>": 2}  # OWL masks queries starting with id 0
    for t in letters + [c + "</w>" for c in letters]:
        vocab[t] = len(vocab)
    (d / "vocab.json").write_text(json.dumps(vocab))
    (d / "merges.txt").write_text("#version: 0.2\n")
    tok = tr.CLIPTokenizer(str(d / "vocab.json"), str(d / "merges.txt"), model_max_length=16)
    proc = tr.Owlv2Processor(image_processor=tr.Owlv2ImageProcessor(size={"height": 64, "width": 64}), tokenizer=tok)
    small = {"hidden_size": 32, "intermediate_size": 37, "num_attention_heads": 2, "num_hidden_layers": 1}
    ids = {"bos_token_id": 1, "eos_token_id": 2, "pad_token_id": 2}
    cfg = tr.Owlv2Config(text_config={**small, **ids, "vocab_size": len(vocab), "max_position_embeddings": 16},
                         vision_config={**small, "image_size": 64, "patch_size": 16}, projection_dim=32)
    import torch

    torch.manual_seed(0)
    model = tr.Owlv2ForObjectDetection(cfg)
    with torch.no_grad():  # every box as large as the image, centred on its patch: each holds the middle
        model.box_head.dense2.weight.zero_()
        model.box_head.dense2.bias.copy_(torch.tensor([0.0, 0.0, 10.0, 10.0]))
    model.save_pretrained(d)
    proc.save_pretrained(d)
    return d


def test_the_adapter_grounds_the_best_box_of_any_camera(tiny_owlv2):
    from test_frontend import twin_capture

    g = OwlV2Grounder(str(tiny_owlv2), threshold=0.0)
    w, obj, cap = twin_capture("hammer")
    frames = [c.capture() for c in w.cameras]
    region = g.ground("grasp the hammer by the handle", cap.segmentation, frames)
    assert region.part == "handle"
    best = max(g.last_boxes, key=lambda b: b["score"])
    assert len(g.last_boxes) == len(frames)
    u0, v0, u1, v1 = best["box"]
    seg = cap.segmentation
    v, u = seg.pixels[:, 0], seg.pixels[:, 1]
    inside = (seg.frame_index == best["camera"]) & (u >= u0) & (u <= u1) & (v >= v0) & (v <= v1)
    assert np.array_equal(region.mask, inside) and region.mask.any()
    h, wd = frames[0].color.shape[:2]
    assert 0 <= u0 <= u1 < wd and 0 <= v0 <= v1 < h
    with pytest.raises(ValueError, match="found no 'hammer handle' above score 2"):
        OwlV2Grounder(str(tiny_owlv2), threshold=2.0).ground("grasp the hammer by the handle", seg, frames)
    with pytest.raises(ValueError, match="needs the capture's colour images"):
        g.ground("grasp the hammer by the handle", seg)


def test_a_twin_trial_runs_with_the_detector_grounding_the_part(tiny_owlv2, tmp_path):
    out = tmp_path / "run"
    assert main(["trial", "--backend", "sim", "--object", "hammer", "--grounder", "owlv2", "--grounder-model",
                 str(tiny_owlv2), "--method", "ag", "--perturbation", "none", "--episodes", "1", "--out", str(out),
                 "--quiet"]) == 0
    rec = json.loads((out / "episodes.jsonl").read_text().splitlines()[0])
    assert rec["capture"]["region"]["part"] == "handle" and rec["capture"]["grounder_boxes"]
    assert json.loads((out / "run.json").read_text())["grounder"] == "owlv2"
