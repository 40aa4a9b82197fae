"""A pipeline that guides later (`Pipeline(guide_later=True)`, the offline replay that does
not log its captures as it goes) gives the rows, the newest guidance, the sample lines and
the capture log lines of the one that guides in line after each capture, and none of the
guidance's cost while no one asks for it."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from axbycz_calib.data import guidance as guidance_mod
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.io.bag import PoseBagReader
from axbycz_calib.sim.recording import write_bag
from axbycz_calib.sim.settings import StreamSettings

PARAMS = {"capture_mode": "continuous", "estimate_time_offset": True, "max_samples": 100_000}


@pytest.fixture(scope="module")
def poses(tmp_path_factory):
    """The poses of a simulated bag with a time offset: samples taken while moving wait
    for their tracker windows, so some captures are kept in batches."""
    bag = tmp_path_factory.mktemp("later") / "later.mcap"
    write_bag(bag, StreamSettings(configurations=5, seed=7, time_offset=0.01))
    with PoseBagReader([bag], Settings.from_params(PARAMS).topics, poses=True) as r:
        return [(key, pose) for key, pose, _ in r]


def _replay(poses, later: bool, caplog, remove_at: int | None = None) -> tuple[Pipeline, list[str]]:
    caplog.clear()
    pipe = Pipeline(Settings.from_params(PARAMS), guide_later=later)
    with caplog.at_level(logging.INFO, logger="axbycz_calib"):
        for k, (key, pose) in enumerate(poses):
            pipe.add_pose(key, pose)
            if k == remove_at:
                pipe.remove_last()
        pipe.release_waiting()
        pipe.guidance_rows()  # the later one guides here
    return pipe, [r.getMessage() for r in caplog.records if r.name.startswith("axbycz_calib.data.")]


def _same_rows(a, b) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        assert ra.keys() == rb.keys()
        for k in ra:
            if isinstance(ra[k], np.ndarray) or isinstance(rb[k], np.ndarray):
                assert np.array_equal(ra[k], rb[k]), k
            else:
                assert ra[k] == rb[k], k


def test_guided_later_equals_guided_in_line(poses, caplog):
    inline, lines_inline = _replay(poses, False, caplog, remove_at=len(poses) // 2)
    later, lines_later = _replay(poses, True, caplog, remove_at=len(poses) // 2)
    assert len(inline) > 30
    assert lines_later == lines_inline and any("captured at t =" in ln for ln in lines_inline)
    assert any(ln.startswith("removed sample") for ln in lines_inline)  # the removal between captures
    assert any("captured at t =" in ln and "next:" not in ln for ln in lines_inline)  # a batch of captures
    assert sum(ln.count("captured at t =") for ln in lines_inline) == inline.counters()["samples.captured"]
    _same_rows(later.guidance_rows(), inline.guidance_rows())
    g_in, g_later = inline.guidance(), later.guidance()
    assert g_in is not None and g_later is not None
    assert g_later.hint == g_in.hint and np.array_equal(g_later.sigma, g_in.sigma)
    assert np.array_equal(g_later.d2, g_in.d2)
    assert later.sample_lines() == inline.sample_lines()
    assert np.array_equal(later.samples().A, inline.samples().A)


def test_guided_later_costs_nothing_until_asked(poses, monkeypatch):
    calls = []
    real = guidance_mod.Guide.update
    monkeypatch.setattr(guidance_mod.Guide, "update", lambda self, *a: calls.append(len(a[0])) or real(self, *a))
    pipe = Pipeline(Settings.from_params(PARAMS), guide_later=True)
    for key, pose in poses:
        pipe.add_pose(key, pose)
    pipe.release_waiting()
    assert calls == [0]  # only the guidance of the (no) reloaded samples
    rows = pipe.guidance_rows()
    assert len(rows) == len(calls) - 1 > 30
    assert calls[1:] == sorted(calls[1:]) and calls[-1] == len(pipe)  # each capture on the samples it had
    assert [r["index"] for r in rows] == [n - 1 for n in calls[1:]]
