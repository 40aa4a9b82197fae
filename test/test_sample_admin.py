"""Sample management (issue 12): ~/list_samples lines, ~/remove_last as an appended removal
record, and the same sample set after a crash and a resume and in the offline replay."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest

from axbycz_calib.apps import offline
from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.data.params import Settings
from axbycz_calib.data.pipeline import Pipeline
from axbycz_calib.data.store import Sample, SampleStore, read_samples_file
from axbycz_calib.io.result import read_result
from axbycz_calib.sim import paper

NOISE = {"noise_rot_a_deg": 0.05, "noise_trans_a_mm": 0.3, "noise_rot_b_deg": 0.1, "noise_trans_b_mm": 0.5,
         "noise_rot_c_deg": 0.05, "noise_trans_c_mm": 0.3}
LINE = re.compile(r"^(\d+): t = ([\d.]+) s, residual ([\d.]+) deg ([\d.]+) mm, (ok|high|OUTLIER)$")


def _data():
    d = paper.paper_samples(np.random.default_rng(5), 14, "low", gaussian=True)
    d.B[5, :3, 3] += [0.0, 0.01, 0.0]  # sample 5: 10 mm off, an outlier
    return d


def test_remove_list_resume_round_trip(tmp_path, capsys):
    d = _data()
    path = tmp_path / "samples.jsonl"
    s = Settings.from_params({"samples_file": str(path), **NOISE})
    p = Pipeline(s, SampleStore(path, 100))
    for i in range(14):
        assert p.add_sample(Sample(float(i), d.A[i], d.B[i], d.C[i])).index == i
    lines = p.sample_lines()
    assert len(lines) == 14
    parsed = [LINE.match(ln) for ln in lines]
    assert all(parsed), lines
    assert [int(m.group(1)) for m in parsed] == list(range(14))
    assert [m.group(5) for m in parsed].count("OUTLIER") == 1 and parsed[5].group(5) == "OUTLIER"
    g = p.guidance()
    assert float(parsed[3].group(3)) == pytest.approx(np.degrees(g.rot_residuals[3]), abs=1e-3)
    assert float(parsed[3].group(4)) == pytest.approx(g.trans_residuals[3] * 1000, abs=1e-2)

    assert p.remove_last().startswith("removed sample 13 (t = 13.000 s); 13 samples left")
    assert p.remove_last().startswith("removed sample 12")
    assert p.add_sample(Sample(20.0, d.A[13], d.B[13], d.C[13])).index == 12  # index 12 again
    assert len(p.sample_lines()) == 13 and p.sample_lines()[12].startswith("12: t = 20.000 s")
    want = np.r_[np.arange(12.0), 20.0]

    # The file: 14 records, 2 removal records, 1 record; no rewrite
    recs = [json.loads(x) for x in path.read_text().splitlines()[1:]]
    assert [r.get("remove") for r in recs if "remove" in r] == [13, 12]
    assert len(recs) == 17
    # A crash (the store is never closed) and a resume: the same set, the same list
    again = Pipeline(s.replace(resume=True), SampleStore(path, 100, resume=True))
    smp = again.samples()
    assert np.array_equal(smp.stamps, want)
    assert np.array_equal(smp.B[12], d.B[13]) and np.array_equal(smp.A[11], d.A[11])
    assert again.sample_lines() == p.sample_lines()
    assert np.array_equal(read_samples_file(path).stamps, want)

    # The offline replay of the samples file honours the removals too: the same answer
    out = tmp_path / "result.yaml"
    capsys.readouterr()
    assert offline.main([str(path), "--output", str(out), "--set", "samples_file=''"]) == 0
    text = capsys.readouterr().out
    assert "Read 13 samples" in text and "Guidance per capture" in text
    live = p.solve().result
    rec = read_result(out)
    assert np.allclose(rec.transforms["X"].matrix, live.X, atol=1e-9)
    assert rec.samples_used == 13


def test_removal_record_must_name_the_newest_sample(tmp_path):
    d = _data()
    path = tmp_path / "samples.jsonl"
    with SampleStore(path, 10) as st:
        for i in range(3):
            st.append(Sample(float(i), d.A[i], d.B[i], d.C[i]))
    with open(path, "a") as f:
        f.write('{"remove": 0, "stamp": 0.0}\n')
        f.write('{"remove": 2, "stamp": 2.0}\n')  # well-formed last line: judged, not skipped
    with pytest.raises(CalibrationError, match=r"line 5 .*removal of sample 0, but the newest sample there is 2"):
        read_samples_file(path)


def test_remove_last_on_empty_and_memory_only():
    d = _data()
    p = Pipeline(Settings.from_params({"samples_file": ""}))
    assert p.remove_last() == "no sample to remove"
    p.add_sample(Sample(1.0, d.A[0], d.B[0], d.C[0]))
    assert p.remove_last().startswith("removed sample 0") and len(p) == 0
    assert p.guidance().n == 0 and p.guidance().hint == "capture a first sample"


def test_paged_list_round_trips_the_samples_file(tmp_path):
    """~/list_samples by pages (list_samples_range 'first:stop', '-N:' the newest N): the
    pages put together are the whole list, and their indices and stamps are the samples
    file's, removal records applied."""
    from axbycz_calib.data.params import sample_range, validate_param

    d = paper.paper_samples(np.random.default_rng(6), 40, "low", gaussian=True)
    path = tmp_path / "samples.jsonl"
    p = Pipeline(Settings.from_params({"samples_file": str(path), **NOISE}), SampleStore(path, 100))
    for i in range(40):
        p.add_sample(Sample(0.5 * i, d.A[i], d.B[i], d.C[i]))
    p.remove_last()  # 39 samples left, the file says so by a removal record
    whole = p.sample_lines()
    pages = []
    for first in range(0, 45, 7):
        pages += p.sample_lines(sample_range(f"{first}:{first + 7}"))
    assert pages == whole and len(whole) == 39
    on_file = read_samples_file(path)
    parsed = [LINE.match(ln) for ln in pages]
    assert all(parsed), pages
    assert [int(m.group(1)) for m in parsed] == list(range(len(on_file)))
    assert [float(m.group(2)) for m in parsed] == [round(float(t), 3) for t in on_file.stamps]
    assert p.sample_lines(sample_range("-5:")) == whole[-5:] and whole[-1].startswith("38: t = 19.000 s")
    assert p.sample_lines(sample_range("100:")) == [] and sample_range("") == slice(None)
    for bad in ("5", "a:b", "1:2:3", "-"):
        assert validate_param("list_samples_range", bad).startswith("must be a slice of sample indices"), bad
