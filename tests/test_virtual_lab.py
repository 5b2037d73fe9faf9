"""`dagrd lab emulate`, the virtual lab in its own process, and the real backend against its
lab.toml unchanged: a two-episode trial (the same episodes as the twin's and the emulated
lab's, through the one runner), the calibrations, the lab check and an injected fault."""

import json
import math

import numpy as np

import pytest

from conftest import controller_said
from sim_twin.camera import look_at
from sim_twin.world import TwinConfig
from trials.cli import main
from trials.episodes.spec import TrialSpec
from trials.episodes.trial import run_trial
from trials.lab.trial import run_lab_trial
from trials.lab.virtual_backend import emulated_backend
from trials.lab.virtual_client import VirtualLabClient, VirtualLabProcess
from trials.results.evaluate import LIFT_RISE_M, TASK_POS_TOL, TASK_YAW_TOL
from trials.results.record import FIELDS

# How far a lab path's grasp may land from the twin's on the same episode: the lab path reads
# its contacts in real time, the twin in step with its plant.
SAME_GRASP = (0.008, math.radians(8.0))
# How far apart two backends may read the contact of the same sweep: the lab paths read it in
# real time, and a loaded machine reads it late (at 0.05 m/s: 3.2 mm apart on a quiet machine,
# 10.4 mm with a busy loop beside the suite). A contact in a wrong frame or on a wrong axis is
# centimetres off.
SAME_CONTACT = 0.02

pytestmark = [pytest.mark.timeout(600), pytest.mark.xdist_group("virtual-lab")]  # one lab, one worker


@pytest.fixture(scope="module")
def vlab(tmp_path_factory):
    lab = VirtualLabProcess("hammer", tmp_path_factory.mktemp("vlab"))
    yield lab
    lab.close()


@pytest.fixture(scope="module")
def handle_box(vlab) -> str:
    """The --part-box a person would draw on camera 0 for the hammer's handle."""
    client = VirtualLabClient(vlab.state["address"] + ":30201")
    try:
        return f"handle:0:{','.join(map(str, client.call('part_box', part='handle', camera=0)['box']))}"
    finally:
        client.close()


@pytest.fixture(scope="module")
def real_run(vlab, handle_box, tmp_path_factory):
    """A two-episode trial of the real backend, unchanged, against the virtual lab's lab.toml."""
    out = tmp_path_factory.mktemp("real") / "run"
    rc = main(["trial", "--backend", "real", "--config", str(vlab.lab_toml), "--object", "hammer", "--part-box",
               handle_box, "--episodes", "2", "--out", str(out), "--yes", "--quiet"])
    assert rc == 0
    return [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]


def test_a_real_backend_trial_runs_against_the_virtual_lab(vlab, real_run):
    records = real_run
    assert [r["episode"] for r in records] == [0, 1] and all(r["backend"] == "real" for r in records), \
        ([(r["episode"], r["outcome"], r["abort_reason"]) for r in records], controller_said(vlab.state["address"]))
    assert all(r["outcome"] in ("task_success", "lift_only", "failure") for r in records)
    assert all(r["capture"]["region"]["part"] == "handle" for r in records)
    # a lift the lab judged held is one it saw the object rise 4 cm in
    assert all(r["lift_rise_m"] >= LIFT_RISE_M for r in records if r["lift_success"]), records
    assert len(list((vlab.directory / "captures").glob("*.db3"))) >= 4  # each capture a RealSense recording


def test_the_twin_the_emulated_lab_and_the_real_backend_share_one_runner(real_run, handle_box, tmp_path):
    """The same episodes through the twin, the emulated lab and the real backend (on the virtual
    lab, through lab.toml), all three grounded by the same drawn box: the same record keys in
    the schema's order, the same perturbations. Where two backends probed the same lines, they
    read the same contacts (within SAME_CONTACT), lift alike, and land their grasps within
    SAME_GRASP of each other. A contact read in real time can move the belief enough to route
    the next probe elsewhere; from there the episode is the method's own, not the runner's, and
    only the contacts of the lines both probed first are compared. (Held to a widened strict
    limit instead, such an episode failed a CI run: the real path's second sweep took the other
    of two lines of nearly equal score, and its belief settled 32 mm off, as the twin's would
    have on those contacts.)"""
    spec = TrialSpec("hammer", "da-grd-pi", episodes=2, seed=0, part_boxes=(handle_box,))  # grounded alike
    records = {"sim": run_trial(spec, tmp_path / "sim", progress=False, echo=lambda *a: None).records, "real": real_run}
    lab, devices, operator, grounder = emulated_backend(spec, tmp_path / "emulated")
    records["emulated"] = run_lab_trial(spec, lab, tmp_path / "emulated" / "run", operator, backend="emulated",
                                        devices=devices, grounder=grounder, progress=False,
                                        echo=lambda *a: None).records
    for backend, recs in records.items():
        assert [r["episode"] for r in recs] == [0, 1], \
            (backend, [r["abort_reason"] for r in recs], controller_said(tmp_path / "emulated" / "virtual-lab"))
        for r in recs:
            assert list(r) == list(FIELDS), backend
            assert r["backend"] == backend and r["perturbation"]["mode"] == "random"
    sim, lab_rec = records["sim"][0], records["emulated"][0]  # what does not apply is null, what does is set
    assert sim["sim_s"] is not None and lab_rec["sim_s"] is None
    assert sim["recording"] is None and lab_rec["recording"] is not None
    assert sim["judged_against"] is None and lab_rec["judged_against"] == "cameras"
    def said(r) -> str:  # one line an episode, so that a failure shows every backend's whole
        e = r["grasp_error"]
        err = f"{1000 * e['pos_m']:.1f} mm {math.degrees(e['yaw_rad']):.1f} deg" if e else "no grasp"
        last = (r["steps"] or [{}])[-1].get("outcome") or {}
        rise = "-" if r["lift_rise_m"] is None else f"{1000 * r['lift_rise_m']:.0f} mm"
        return (f"ep {r['episode']}: {r['outcome']}, lift {r['lift_success']} (last step caught "
                f"{last.get('caught')}, held {last.get('lifted')}; rise {rise}), probes {r['probes']}, {err}"
                + (f", {r['abort_reason']}" if r.get("abort_reason") else ""))

    def lines(r) -> list:  # the probes an episode made, by the planner's names for them
        return [step["action"].get("label") for step in r["steps"] if step["kind"] == "probe"]

    def contacts(r) -> list:  # (the sweep, its first contact point or None) of each probe
        return [(step["action"], ((step["outcome"] or {}).get("contact") or {}).get("points", [None])[0])
                for step in r["steps"] if step["kind"] == "probe"]

    def same_sweep(u, v) -> bool:  # a label names a line of the belief it was planned on: compare the lines
        return (u["kind"] == v["kind"] == "horizontal" and abs(u["heading"] - v["heading"]) < 0.01
                and abs(u["z"] - v["z"]) < 0.002 and math.dist(u["start"], v["start"]) < 0.002)

    seen = "\n".join(f"{b:>9} {said(r)}: {lines(r)}" for b, recs in records.items() for r in recs)
    tol_m, tol_rad = SAME_GRASP
    for k in range(len(records["sim"])):
        for a, b in (("sim", "emulated"), ("sim", "real"), ("emulated", "real")):
            ra, rb = records[a][k], records[b][k]
            for pa, pb in zip(contacts(ra), contacts(rb)):  # the sweeps both made, in order, until they part
                if not same_sweep(pa[0], pb[0]):
                    break
                assert (pa[1] is None) == (pb[1] is None), seen
                if pa[1] is not None:
                    assert math.dist(pa[1], pb[1]) <= SAME_CONTACT, (pa, pb, seen)
            if lines(ra) != lines(rb):
                continue
            assert rb["lift_success"] == ra["lift_success"], seen
            e, t = rb["grasp_error"], ra["grasp_error"]
            assert (e is None) == (t is None), seen
            if t is None:
                continue
            assert abs(e["pos_m"] - t["pos_m"]) <= tol_m and abs(e["yaw_rad"] - t["yaw_rad"]) <= tol_rad, seen
            over = t["pos_m"] > TASK_POS_TOL + tol_m or t["yaw_rad"] > TASK_YAW_TOL + tol_rad
            under = t["pos_m"] < TASK_POS_TOL - tol_m and t["yaw_rad"] < TASK_YAW_TOL - tol_rad
            if a == "sim" and (over or under):
                assert rb["outcome"] == ra["outcome"], seen
    drawn = {b: [tuple(round(r["perturbation"][k], 9) for k in ("dx_m", "dy_m", "dyaw_rad")) for r in recs]
             for b, recs in records.items()}
    assert drawn["sim"] == drawn["emulated"] == drawn["real"]


def test_a_part_box_is_the_parts_own_pixels_where_the_object_lies_now(vlab):
    """The box a person would draw: the part's own pixels, wherever the object is (moved 3 cm,
    the box moves in the image as the handle's centre does, to 3 pixels), and the same box again
    once the object is placed back. (Taken from the points inside the part's box at the nominal
    pose, it was the table's there: its centre moved 6 pixels down where the handle's moved 10 right
    and 5 up.)"""
    client = VirtualLabClient(vlab.state["address"] + ":30201")
    try:
        client.call("place")
        rest = client.call("part_box", part="handle", camera=1)["box"]
        client.call("perturb", d=[0.0, 0.03, 0.0], pivot=[0.5, 0.0])
        moved = client.call("part_box", part="handle", camera=1)["box"]
        client.call("place")
        again = client.call("part_box", part="handle", camera=1)["box"]
    finally:
        client.close()
    spec = TwinConfig().cameras[1]
    K, T = spec.intrinsics(), look_at(spec.eye, spec.target)

    def pixel(p):
        x, y, z = T[:3, :3].T @ (np.asarray(p, float) - T[:3, 3])
        return np.array([K[0, 0] * x / z + K[0, 2], K[1, 1] * y / z + K[1, 2]])

    handle = np.array([0.47, 0.0, 0.0125])  # the handle's centre at the nominal pose
    expected = pixel(handle + [0.0, 0.03, 0.0]) - pixel(handle)
    centre = lambda b: np.array([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2])
    assert again == rest
    assert np.abs((centre(moved) - centre(rest)) - expected).max() <= 3, (rest, moved, expected)


def test_the_urcap_gripper_socket_answers_on_the_controllers_address(vlab):
    import socket

    with socket.create_connection((vlab.state["address"], 63352), timeout=5) as s:
        f = s.makefile("rw")
        f.write("GET STA\n")
        f.flush()
        assert f.readline().split()[0] == "STA"  # as the URCap on a robot answers


@pytest.mark.parametrize("kind", ["gripper", "fsr", "ft"])
def test_the_calibrations_rehearse_on_it_with_its_hand_pressing(vlab, tmp_path, kind, capsys, monkeypatch):
    import io

    monkeypatch.setattr("sys.stdin", io.StringIO("\n" * 10))  # the gripper's "press Enter"
    # The contact procedures shortened (a lab's quick re-check): 1 s at rest, one press per pad,
    # a validation of 2 s at rest and one press per pad.
    short = {"fsr": ["--rest-s", "1", "--presses", "1", "--validate-rest-s", "2", "--validate-presses", "1"],
             "ft": ["--rest-s", "1", "--validate-rest-s", "2", "--validate-presses", "1"], "gripper": []}[kind]
    assert main(["calibrate", kind, "--backend", "real", "--config", str(vlab.lab_toml), "--out", str(tmp_path),
                 *short]) == 0
    out = capsys.readouterr().out
    assert f"wrote {tmp_path}" in out
    if kind != "gripper":
        presses = 2 if kind == "fsr" else 1  # one per pad, or one on the wrist
        assert f"0 false triggers in 2 s at rest; {presses} of {presses} presses detected" in out, out
        assert "virtual lab: pressing" in out


def test_the_lab_check_passes_against_it_and_an_injected_fault_fails_its_line(vlab, capsys):
    assert main(["lab", "check", "--config", str(vlab.lab_toml)]) == 0
    assert "lab check: all" in capsys.readouterr().out
    VirtualLabClient(vlab.state["address"] + ":30201").call("inject", fault="ft300-silent")
    assert main(["lab", "check", "--config", str(vlab.lab_toml)]) == 1
    assert "FAILED (first: ft300 frame rate)" in capsys.readouterr().out
