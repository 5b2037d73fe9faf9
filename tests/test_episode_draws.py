"""Every (object, episode) of a run is drawn on its own, and only the methods share a draw:
seeded by (seed, episode) alone, the objects of an episode index met one perturbation and one
realism draw, and pooled intervals counted them as independent."""

from dataclasses import replace

from trials.episodes.bench import run_bench
from trials.episodes.runner import drawn_perturbation
from trials.episodes.spec import TrialSpec
from trials.episodes.twin_setup import episode_world
from trials.results.log import read_log

OBJECTS = ("airplane", "binoculars", "cube", "hammer", "mouse")


def test_objects_of_an_episode_index_draw_their_own_perturbation_and_world_and_methods_share_them():
    base = TrialSpec(object="airplane", method="da-grd-pi", seed=777, realism="lab")
    for episode in range(3):
        moves = {o: drawn_perturbation(replace(base, object=o), episode) for o in OBJECTS}
        assert len(set(moves.values())) == len(OBJECTS)
        worlds = {o: episode_world(replace(base, object=o), episode)[1] for o in OBJECTS}
        assert len({w.cameras[0].registration for w in worlds.values()}) == len(OBJECTS)
        for o in OBJECTS:  # the pairing: every method meets the same draw
            other = replace(base, object=o, method="lgws-a")
            assert drawn_perturbation(other, episode) == moves[o]
            assert episode_world(other, episode)[1] == worlds[o]
            assert other.episode_seed(episode) == replace(base, object=o).episode_seed(episode)
    assert drawn_perturbation(base, 0) != drawn_perturbation(base, 1)
    assert drawn_perturbation(base, 0) != drawn_perturbation(replace(base, seed=778), 0)


def test_a_bench_logs_each_object_its_own_perturbation_and_the_same_one_for_every_method(tmp_path):
    run_bench(["cube", "hammer"], ["ag", "lgws"], 1, 5, 1, tmp_path / "b", progress=False)
    recs = read_log(tmp_path / "b")
    moved = {(r["object"], r["method"]): tuple(r["perturbation"][k] for k in ("dx_m", "dy_m", "dyaw_rad"))
             for r in recs}
    assert moved[("cube", "ag")] == moved[("cube", "lgws")]
    assert moved[("hammer", "ag")] == moved[("hammer", "lgws")]
    assert moved[("cube", "ag")] != moved[("hammer", "ag")]
