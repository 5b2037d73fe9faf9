"""The convex pieces kept between runs are the ones V-HACD computes, a damaged file is computed
again, and a cache that cannot be written costs only the time."""

import numpy as np
import trimesh

from sim_twin import asset_cache
from sim_twin.objects import _decompose


def _mesh():
    m = trimesh.creation.torus(0.04, 0.012, major_sections=24, minor_sections=10)
    m.apply_translation([0, 0, 0.012])
    return m


def _same(a, b) -> bool:
    return len(a) == len(b) and all(np.array_equal(va, vb) and np.array_equal(fa, fb)
                                    for (va, fa), (vb, fb) in zip(a, b))


def test_cached_pieces_are_the_computed_ones_and_a_damaged_file_is_recomputed(tmp_path, monkeypatch):
    monkeypatch.setenv("DAGRD_CACHE_DIR", str(tmp_path))
    fresh = _decompose(_mesh(), "ring", max_hulls=8)
    files = list(tmp_path.glob("pieces-*.npz"))
    assert len(files) == 1 and len(fresh) >= 2
    calls = []
    monkeypatch.setattr(trimesh.decomposition, "convex_decomposition",
                        lambda *a, **k: calls.append(1) or [])
    assert _same(_decompose(_mesh(), "ring", max_hulls=8), fresh) and not calls  # from the file
    files[0].write_bytes(files[0].read_bytes()[:100])  # cut short, as by a full disk
    monkeypatch.undo()
    monkeypatch.setenv("DAGRD_CACHE_DIR", str(tmp_path))
    assert _same(_decompose(_mesh(), "ring", max_hulls=8), fresh)
    assert _same(asset_cache.cached_pieces(files[0].stem.removeprefix("pieces-"), lambda: ()), fresh)


def test_other_parameters_are_another_entry_and_an_unwritable_cache_is_no_error(tmp_path, monkeypatch):
    v, f = _mesh().vertices, _mesh().faces
    assert asset_cache.pieces_key(v, f, max_hulls=8) != asset_cache.pieces_key(v, f, max_hulls=16)
    blocked = tmp_path / "file"
    blocked.write_text("not a directory")
    monkeypatch.setenv("DAGRD_CACHE_DIR", str(blocked / "cache"))
    assert len(_decompose(_mesh(), "ring", max_hulls=8)) >= 2
