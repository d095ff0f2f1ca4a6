"""The user cache (cmsr_fmu/cache.py): arrays kept across processes by content key, verified
before use, recomputed when damaged; plate modes come from it on a second start."""

from __future__ import annotations

import numpy as np
import pytest

from cmsr_fmu import cache, config
from cmsr_fmu.system import CMSRSystem, _clamped_modes

from .conftest import MODELS


@pytest.fixture
def private_cache(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path / "cache"))
    return tmp_path / "cache"


def test_arrays_are_computed_once_and_verified(private_cache):
    calls = []

    def compute():
        calls.append(1)
        return {"x": np.arange(3.0)}

    key = {"what": "test", "n": 3}
    assert np.array_equal(cache.cached_arrays("t", key, compute)["x"], [0, 1, 2])
    assert np.array_equal(cache.cached_arrays("t", key, compute)["x"], [0, 1, 2]) and len(calls) == 1
    (entry,) = (private_cache / "t").glob("*.npz")
    entry.write_bytes(entry.read_bytes()[:40])  # damaged: recomputed and replaced
    assert np.array_equal(cache.cached_arrays("t", key, compute)["x"], [0, 1, 2]) and len(calls) == 2
    other = {"what": "test", "n": 4}
    np.savez(entry, __key__=np.array('{"n": 4}'), x=np.zeros(1))  # the file name does not match its key
    assert np.array_equal(cache.cached_arrays("t", key, compute)["x"], [0, 1, 2]) and len(calls) == 3
    assert cache.cached_arrays("t", other, lambda: {"x": np.ones(1)})["x"].tolist() == [1.0]


def test_plate_modes_come_from_the_cache_on_a_second_start(private_cache, monkeypatch):
    cfg = config.load(MODELS / "paper_case.toml")
    _clamped_modes.cache_clear()
    first = CMSRSystem(cfg).plate_modes
    _clamped_modes.cache_clear()

    def no_solve(**kw):
        raise AssertionError("the plate was solved again")

    from cmsr_fmu import plate

    monkeypatch.setattr(plate, "clamped_plate_modes", no_solve)
    second = CMSRSystem(cfg).plate_modes
    assert np.array_equal(first.shapes, second.shapes) and np.array_equal(first.frequencies, second.frequencies)
    _clamped_modes.cache_clear()
