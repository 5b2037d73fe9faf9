"""Protective stops in the twin come from the robot pressing on something, not from the
executor's habits or a physics step's impulse. Both episodes stopped every method of the seed-7
benchmark before this was fixed."""

import pytest

from trials.episodes.spec import TrialSpec
from trials.episodes.twin_world import run_twin_episode as run_episode


@pytest.mark.parametrize("method, episode, why", [
    ("ag", 5, "the stale grasp slipped out on the way up; the closed fingers were set down blind onto the dropped "
              "binoculars (80 N)"),
    ("lgws", 4, "a scan tipped the binoculars; the barrel landing back gave one 2 ms step of 190 N against the "
                "finger, with 5 N around it"),
])
def test_binoculars_episodes_that_stopped_the_arm_now_run_to_an_outcome(method, episode, why):
    rec = run_episode(TrialSpec("binoculars", method, seed=7), episode)
    assert rec["outcome"] != "aborted", f"{why}: {rec.get('abort_reason')}"
    assert rec["mujoco_warnings"] == {}
