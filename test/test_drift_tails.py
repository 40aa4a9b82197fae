"""The drift watch's heavy tails in the product: a calibration fits Student's t to its own
samples' whitened residuals, the result file keeps it (``noise: tail_dof, tail_scale``;
Gaussian residuals stay Gaussian: ``tail_dof: null``), and ``axbycz_offline --verify``
watches under the reference's tails (the node's watch takes the same `Reference.drift`)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml

from axbycz_calib.apps import offline
from axbycz_calib.core.points import calibrate_points
from axbycz_calib.data.params import Settings
from axbycz_calib.data.solve import tails_of
from axbycz_calib.data.store import Samples, write_samples_file
from axbycz_calib.io.reference import load_reference, reference_of
from axbycz_calib.io.result import from_calibration, write_result
from axbycz_calib.sim import paper as sim
from axbycz_calib.sim.points import point_noise_model, point_samples

NM = sim.noise_model("high")
NOISE = [f"--set=noise_{k}={v!r}" for k, v in (
    ("rot_a_deg", math.degrees(NM.rot_a)), ("trans_a_mm", NM.trans_a * 1e3), ("rot_b_deg", math.degrees(NM.rot_b)),
    ("trans_b_mm", NM.trans_b * 1e3), ("rot_c_deg", math.degrees(NM.rot_c)), ("trans_c_mm", NM.trans_c * 1e3))]


def heavy_samples(rng: np.random.Generator, m: int, loud: float = 0.15, factor: float = 4.0) -> Samples:
    """PUMA samples at high noise, a share `loud` of them (at random places) at `factor`
    times the noise: a scale mixture, heavy-tailed."""
    n_loud = int(round(loud * m))
    lv = sim.resolve_level("high")
    assert lv is not None
    quiet, noisy = sim.puma_samples(rng, m - n_loud, "high"), sim.puma_samples(rng, n_loud, lv.scaled(factor))
    order = rng.permutation(m)
    A, B, C = (np.concatenate([getattr(quiet, k), getattr(noisy, k)])[order] for k in "ABC")
    return Samples(A, B, C, np.arange(m, dtype=float))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("tails")
    rng = np.random.default_rng(11)
    out = {"dir": d}
    g = sim.puma_samples(rng, 300, "high")
    for name, smp in (("heavy", heavy_samples(rng, 300)), ("gauss", Samples(g.A, g.B, g.C, np.arange(300.0))),
                      ("stream", heavy_samples(rng, 1500))):
        write_samples_file(d / f"{name}.jsonl", smp)
        out[name] = str(d / f"{name}.jsonl")
    for name in ("heavy", "gauss"):
        assert offline.main([out[name], "-q", "-o", str(d / f"{name}.yaml"), *NOISE]) == 0
    return out


def test_the_result_file_keeps_the_calibrations_tails(files):
    heavy = yaml.safe_load((files["dir"] / "heavy.yaml").read_text())["noise"]
    gauss = yaml.safe_load((files["dir"] / "gauss.yaml").read_text())["noise"]
    assert heavy["tail_dof"] is not None and 1.0 < heavy["tail_dof"] < 30.0
    assert 0.5 < heavy["tail_scale"] < 2.0  # the quiet samples: about the noise given
    assert gauss["tail_dof"] is None and gauss["tail_scale"] == 1.0
    ref = load_reference(str(files["dir"] / "heavy.yaml"), Settings.from_params({}))
    assert ref.drift.tail_dof == pytest.approx(heavy["tail_dof"]) and ref.drift.tail_scale == heavy["tail_scale"]


def _alarms(stream: str, result, tmp_path, name: str) -> int:
    out = tmp_path / f"{name}.yaml"
    offline.main([stream, "-q", "--verify", str(result), "-o", str(out), *NOISE])
    return len(yaml.safe_load(out.read_text())["drift"]["alarms"])


def test_verify_watches_under_the_references_tails(files, tmp_path):
    """The same heavy-tailed stream without a change: no alarm under the tails the result
    keeps; the same result with its tails removed (a Gaussian watch) alarms."""
    res = files["dir"] / "heavy.yaml"
    doc = yaml.safe_load(res.read_text())
    del doc["noise"]["tail_dof"], doc["noise"]["tail_scale"]
    gauss = tmp_path / "no_tails.yaml"
    gauss.write_text(yaml.safe_dump(doc))
    assert _alarms(files["stream"], res, tmp_path, "t") == 0
    assert _alarms(files["stream"], gauss, tmp_path, "g") >= 1


def test_a_point_calibrations_tails(files):
    """`data.solve.tails_of` of a point tracker's calibration: Gaussian for Gaussian
    samples, finite for a scale mixture; the node's in-memory record and the file read
    back give the watch the same settings."""
    rng = np.random.default_rng(3)
    nm = point_noise_model("high", 25e-6)
    lv = sim.resolve_level("high")
    assert lv is not None
    out = {}
    for name, parts in (("gauss", [point_samples(rng, 300, "high", 25e-6)]),
                        ("heavy", [point_samples(rng, 255, "high", 25e-6),
                                   point_samples(rng, 45, lv.scaled(4.0), 4 * 25e-6)])):
        A, b, C = (np.concatenate([getattr(p, k) for p in parts]) for k in ("A", "b", "C"))
        B = np.tile(np.eye(4), (A.shape[0], 1, 1))
        B[:, :3, 3] = b
        res = calibrate_points(A, b, C, noise=nm)
        out[name] = (res, tails_of(Samples(A, B, C, np.arange(A.shape[0], dtype=float)), res))
    assert out["gauss"][1] == (math.inf, 1.0)
    res, tails = out["heavy"]
    assert tails is not None and 1.0 < tails.dof < 30.0
    settings = Settings.from_params({"tracker_type": "point"})
    rec = from_calibration(res, settings, noise_given=True, tails=tails)
    path = write_result(files["dir"] / "point.yaml", rec)
    live, offline_ref = reference_of(rec, settings, "memory").drift, load_reference(str(path), settings).drift
    assert live == offline_ref and live.tail_dof == tails.dof
