"""``formation_env._records``: the fast builders of the step's frozen records, and deferred fields."""

from __future__ import annotations

import dataclasses
import pickle
import threading

import numpy as np
import pytest

from formation_env._records import Deferred, build, build_deferred


@dataclasses.dataclass(frozen=True)
class _Record(Deferred):
    costly: np.ndarray
    cheap: int


def _counting():
    calls = []

    def fn():
        calls.append(1)
        return np.arange(3.0)

    return fn, calls


def test_build_equals_the_constructor():
    got, want = build(_Record, np.ones(2), 4), _Record(np.ones(2), 4)
    assert np.array_equal(got.costly, want.costly) and got.cheap == want.cheap


def test_a_deferred_field_is_computed_once_on_first_read():
    fn, calls = _counting()
    r = build_deferred(_Record, {"costly": fn}, None, 7)
    assert r.cheap == 7 and not calls
    first = r.costly
    assert np.array_equal(first, np.arange(3.0)) and r.costly is first and len(calls) == 1


@pytest.mark.parametrize("how", ["repr", "replace", "pickle", "fields"])
def test_every_way_of_reading_the_record_sees_the_value(how):
    fn, calls = _counting()
    r = build_deferred(_Record, {"costly": fn}, None, 7)
    if how == "repr":
        assert "costly=array([0., 1., 2.])" in repr(r)
    elif how == "replace":
        assert np.array_equal(dataclasses.replace(r, cheap=8).costly, np.arange(3.0))
    elif how == "pickle":
        back = pickle.loads(pickle.dumps(r))
        assert np.array_equal(back.costly, np.arange(3.0)) and "_deferred" not in back.__dict__
    else:
        assert [f.name for f in dataclasses.fields(r)] == ["costly", "cheap"]
        assert np.array_equal(getattr(r, dataclasses.fields(r)[0].name), np.arange(3.0))
    assert len(calls) == 1


def test_an_unknown_attribute_is_still_an_attribute_error():
    r = build_deferred(_Record, {"costly": _counting()[0]}, None, 7)
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        r.nope  # noqa: B018
    assert not hasattr(build(_Record, np.ones(1), 1), "nope")


def test_concurrent_first_reads_agree():
    fn, calls = _counting()
    r = build_deferred(_Record, {"costly": fn}, None, 7)
    seen = []
    threads = [threading.Thread(target=lambda: seen.append(r.costly)) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(seen) == 8 and all(s is seen[0] for s in seen) and 1 <= len(calls) <= 8
