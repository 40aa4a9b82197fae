"""store: bit-exact round trip, torn last record, bad files, max_samples, resume/backup,
a writer killed with SIGKILL mid-run losing nothing it reported captured, and the export of
in-memory samples (the node's ~/save)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from axbycz_calib.core.errors import CalibrationError
from axbycz_calib.data.store import FORMAT, Sample, SampleStore, read_samples_file, write_samples_file

# Deterministic sample i, shared verbatim by this test and the child process it kills.
GEN = '''
import numpy as np
from axbycz_calib.core.lie import exp_so3, make_pose
def gen(i):
    rng = np.random.default_rng(1000 + i)
    T = [make_pose(exp_so3(rng.normal(size=3)), rng.normal(size=3) * 10.0 ** rng.integers(-3, 3)) for _ in range(3)]
    return float(i) * 0.1 + 1.0 / 3.0, T[0], T[1], T[2]
'''
_ns: dict = {}
exec(GEN, _ns)
gen = _ns["gen"]


def sample(i: int) -> Sample:
    return Sample(*gen(i))


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def test_round_trip_bit_for_bit(tmp_path):
    path = tmp_path / "s.jsonl"
    samples = [sample(i) for i in range(20)]
    # awkward floats too: -0.0, a subnormal, 1/3, a huge lever arm
    odd = samples[0].A.copy()
    odd[0, 3], odd[1, 3], odd[2, 3] = -0.0, 5e-324, 1.0 / 3.0
    samples.append(Sample(1e9 + 0.123456789, odd, samples[1].B * 1.0, samples[2].C))
    with SampleStore(path, 100) as st:
        for s in samples:
            assert st.append(s) is not None
        mem = st.samples()
    back = read_samples_file(path)
    with SampleStore(path, 100, resume=True) as st2:
        again = st2.samples()
    for got in (mem, back, again):
        assert len(got) == len(samples)
        for k, key in enumerate("ABC"):
            assert same_bits(getattr(got, key), np.stack([s[k + 1] for s in samples]))
        assert same_bits(got.stamps, np.array([s.stamp for s in samples]))
    assert np.signbit(back.A[-1, 0, 3])  # -0.0 survived
    # a person can read it: JSON lines, a header, one record per sample
    lines = path.read_text().splitlines()
    assert json.loads(lines[0])["format"] == FORMAT and len(lines) == 1 + len(samples)
    rec = json.loads(lines[5])
    assert rec["index"] == 4 and len(rec["A"]) == 4 and rec["A"][3] == [0.0, 0.0, 0.0, 1.0]


def test_torn_last_record_skipped_then_appending_resumes(tmp_path, caplog):
    path = tmp_path / "s.jsonl"
    with SampleStore(path, 100) as st:
        for i in range(5):
            st.append(sample(i))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 100])  # the last record cut mid-way
    with SampleStore(path, 100, resume=True) as st:
        assert len(st) == 4
        logs = [(r.levelname, r.getMessage()) for r in caplog.records]
        assert len(logs) == 1 and logs[0][0] == "WARNING" and "torn last record" in logs[0][1]
        assert str(path) in logs[0][1] and "byte" in logs[0][1]
        st.append(sample(99))
    back = read_samples_file(path)  # clean again: the torn tail was cut before appending
    assert len(back) == 5 and same_bits(back.A[4], sample(99).A) and same_bits(back.C[3], sample(3).C)


def test_bad_files_one_line_errors(tmp_path):
    path = tmp_path / "s.jsonl"
    with SampleStore(path, 100) as st:
        for i in range(3):
            st.append(sample(i))
    lines = path.read_bytes().split(b"\n")
    lines[2] = lines[2][:40] + b"#garbage" + lines[2][48:]
    path.write_bytes(b"\n".join(lines))
    with pytest.raises(CalibrationError) as ei:
        read_samples_file(path)
    assert f"{path}: line 3" in str(ei.value) and "\n" not in str(ei.value)
    other = tmp_path / "other.jsonl"
    other.write_text('{"hello": 1}\n')
    with pytest.raises(CalibrationError, match="not an axbycz samples file"):
        SampleStore(other, 10, resume=True)
    shape = tmp_path / "shape.jsonl"
    shape.write_text(json.dumps({"format": FORMAT, "version": 1}) + "\n"
                     + json.dumps({"index": 0, "stamp": 1.0, "A": [[1, 0], [0, 1]], "B": [], "C": []}) + "\n"
                     + json.dumps({"index": 1, "stamp": 2.0, "A": [[1, 0], [0, 1]], "B": [], "C": []}) + "\n")
    with pytest.raises(CalibrationError, match=r"line 2 .*'A' has shape \(2, 2\)"):
        read_samples_file(shape)


def test_max_samples_resume_false_backup_and_clear(tmp_path, caplog):
    path = tmp_path / "s.jsonl"
    with SampleStore(path, 3) as st:
        assert [st.append(sample(i)) for i in range(5)] == [0, 1, 2, None, None]
        assert st.full and len(st) == 3
    with SampleStore(path, 3, resume=False) as st:
        assert len(st) == 0
    assert len(read_samples_file(str(path) + ".bak")) == 3
    assert any(".bak" in r.getMessage() for r in caplog.records)
    with SampleStore(path, 10) as st:
        st.append(sample(0))
        st.clear()
        assert len(st) == 0
        st.append(sample(7))
    assert len(read_samples_file(path)) == 1
    mem = SampleStore(None, 2)  # memory only
    mem.append(sample(1))
    assert len(mem.samples()) == 1 and mem.path is None
    assert same_bits(mem.last().B, sample(1).B)


CHILD = GEN + r'''
import sys
from axbycz_calib.data.store import Sample, SampleStore
st = SampleStore(sys.argv[1], 1000000)
i = 0
while True:
    st.append(Sample(*gen(i)))
    print(f"captured {i}", flush=True)
    i += 1
'''


def test_sigkill_loses_nothing_reported(tmp_path, caplog):
    path = tmp_path / "killed.jsonl"
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path)], stdout=subprocess.PIPE, text=True)
    reported = -1
    try:
        deadline = time.monotonic() + 60.0
        for line in proc.stdout:
            reported = int(line.split()[1])
            if reported >= 150 or time.monotonic() > deadline:
                break
        os.kill(proc.pid, signal.SIGKILL)
        rest, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    for line in rest.splitlines():  # lines printed before the kill landed
        reported = int(line.split()[1])
    assert proc.returncode == -signal.SIGKILL
    assert reported >= 150
    with SampleStore(path, 1000000, resume=True) as st:
        got = st.samples()
    logs = [r.getMessage() for r in caplog.records]
    print(f"SIGKILL: {reported + 1} samples reported captured, {len(got)} in the file, warnings: {logs}")
    assert len(got) >= reported + 1  # nothing reported captured is lost (one more may be in the file)
    assert all("torn last record" in m for m in logs)
    for i in range(len(got)):
        t, a, b, c = gen(i)
        assert got.stamps[i] == t and same_bits(got.A[i], a) and same_bits(got.B[i], b) and same_bits(got.C[i], c)


def test_write_samples_file_exports_what_is_in_memory(tmp_path):
    mem = SampleStore(None, 10)
    for i in range(4):
        mem.append(Sample(*gen(i)))
    path = tmp_path / "export.jsonl"
    path.write_text("an older file\n")
    written = write_samples_file(path, mem.samples())
    assert written == path
    assert (tmp_path / "export.jsonl.bak").read_text() == "an older file\n"  # moved aside, not lost
    back = read_samples_file(path)
    assert len(back) == 4
    for name in ("A", "B", "C", "stamps"):
        assert getattr(back, name).tobytes() == getattr(mem.samples(), name).tobytes()
    # No samples at all: a valid file with the header only.
    empty = write_samples_file(tmp_path / "empty.jsonl", SampleStore(None, 3).samples())
    assert len(read_samples_file(empty)) == 0
    # A folder that cannot be made (a file is in the way): one CalibrationError.
    (tmp_path / "a_file").write_text("")
    with pytest.raises(CalibrationError, match="cannot write samples file"):
        write_samples_file(tmp_path / "a_file" / "x.jsonl", mem.samples())


def test_extend_stops_at_max_samples(tmp_path):
    src = SampleStore(None, 10)
    for i in range(5):
        src.append(Sample(*gen(i)))
    dst = SampleStore(tmp_path / "s.jsonl", 3)
    assert dst.extend(src.samples()) == 3 and len(dst) == 3
    assert dst.samples().A.tobytes() == src.samples().A[:3].tobytes()
    s2 = src.samples().sample(2)
    assert s2.stamp == src.samples().stamps[2] and np.array_equal(s2.C, src.samples().C[2])
