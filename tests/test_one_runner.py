"""The twin, the emulated lab and the real backend (on a virtual lab, through lab.toml) run the
same episode through the one runner: the same record keys, the same outcomes."""

import pytest

from trials.episodes.spec import TrialSpec
from trials.episodes.trial import run_trial
from trials.lab.config import load_lab_config
from trials.lab.trial import run_lab_trial
from trials.lab.virtual_backend import emulated_backend
from trials.lab.virtual_client import VirtualLabClient, VirtualLabOperator, VirtualLabProcess
from trials.results.record import FIELDS

SPEC = TrialSpec("hammer", "da-grd-pi", episodes=2, seed=0)


@pytest.fixture(scope="module")
def records(tmp_path_factory):
    out = {"sim": run_trial(SPEC, tmp_path_factory.mktemp("sim"), progress=False, echo=lambda *a: None).records}
    d = tmp_path_factory.mktemp("emulated")
    lab, devices, operator, grounder = emulated_backend(SPEC, d)
    out["emulated"] = run_lab_trial(SPEC, lab, d / "run", operator, backend="emulated", devices=devices,
                                    grounder=grounder, progress=False, echo=lambda *a: None).records
    box = out["emulated"][0]["capture"]["part_boxes"] or None
    vlab = VirtualLabProcess("hammer", tmp_path_factory.mktemp("vlab"))
    try:
        lab = load_lab_config(vlab.lab_toml)
        spec = TrialSpec("hammer", "da-grd-pi", episodes=2, seed=0, part_boxes=tuple(box or ()))
        operator = VirtualLabOperator(VirtualLabClient(lab.virtual_lab.control))
        out["real"] = run_lab_trial(spec, lab, tmp_path_factory.mktemp("real") / "run", operator, backend="real",
                                    grounder=grounder if box is None else None, progress=False,
                                    echo=lambda *a: None).records
    finally:
        vlab.close()
    return out


def test_every_backend_writes_every_key_of_the_schema(records):
    for backend, recs in records.items():
        assert [r["episode"] for r in recs] == [0, 1], backend
        for r in recs:
            assert list(r) == list(FIELDS), backend  # the same keys, in the schema's order
            assert r["backend"] == backend and r["perturbation"]["mode"] == "random"
    # what does not apply to a backend is null there, and set where it does
    sim, lab = records["sim"][0], records["emulated"][0]
    assert sim["sim_s"] is not None and lab["sim_s"] is None
    assert sim["recording"] is None and lab["recording"] is not None
    assert sim["judged_against"] is None and lab["judged_against"] == "cameras"


def test_the_same_episode_ends_the_same_way_through_each(records):
    outcomes = {b: [r["outcome"] for r in recs] for b, recs in records.items()}
    assert outcomes["sim"] == outcomes["emulated"] == outcomes["real"], outcomes
    perturbations = {b: [tuple(round(r["perturbation"][k], 9) for k in ("dx_m", "dy_m", "dyaw_rad")) for r in recs]
                     for b, recs in records.items()}
    assert perturbations["sim"] == perturbations["emulated"] == perturbations["real"]
