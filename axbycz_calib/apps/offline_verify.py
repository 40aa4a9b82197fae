"""`axbycz_offline INPUT --verify RESULT [--repair] [--output NEW.yaml]`: the replay's samples
scored against a stored calibration instead of solved.

Owns that step of the replay: the reference read and checked before the replay
(`io.reference.load_reference`: one line and exit 2 when it is missing, unreadable, of
another cell's frames or without a covariance), the drift watch over the samples in
capture order and the verification of all of them (`data.drift_watch.Watch`), their lines
in the summary, the ``verify:`` and ``drift: alarms:`` sections of the result file, the
repair of the moved transform (``--repair``: from the samples after the change, the other
two held at RESULT's values), and the exit code: 0 consistent, 4 not.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from axbycz_calib.core.errors import CalibrationError, NotEnoughSamplesError
from axbycz_calib.data.drift_watch import Watch, verdict_line
from axbycz_calib.data.store import Samples
from axbycz_calib.io.reference import Reference, drift_section, repaired_record, verify_section
from axbycz_calib.io.result import write_result
from axbycz_calib.io.urdf import write_result_files

__all__ = ["EXIT_NOT_CONSISTENT", "run_verify"]

#: Exit code of a verification that found the calibration not consistent with the samples.
EXIT_NOT_CONSISTENT = 4


def run_verify(ref: Reference, samples: Samples, output: Path | None, do_repair: bool, inputs: Sequence[str],
               say: Callable[[Sequence[str]], None], warn: Callable[[str], None]) -> int:
    """Watch and verify `samples` against `ref`; the summary through `say`; the result file
    (RESULT's record with the verdict, or the repaired one) to `output`; the exit code."""
    if len(samples) == 0:
        raise NotEnoughSamplesError("no samples captured: nothing to verify the calibration on")
    watch = Watch(ref.poses, ref.covariance, ref.noise, config=ref.drift, model=ref.model)
    lines = watch.add(samples.A, samples.B, samples.C, samples.stamps)
    v = watch.verify()
    alarms = watch.alarms
    say(["", f"Verify against {ref.where}: " + verdict_line(v),
         f"Drift watch over the {len(samples)} samples in capture order: "
         + (f"{len(alarms)} alarm(s)" if alarms else "no alarm")] + ["  " + ln for ln in lines if "MOVED" in ln])
    record: Any = ref.record
    written = False
    if do_repair:
        try:
            got = watch.repair()
        except CalibrationError as exc:
            warn(f"--repair: {exc}")
        else:
            rep = got.repair
            record = repaired_record(ref, rep, got.residuals, "repair",
                                     {"repair_inputs": [str(b) for b in inputs], "first_sample": got.first})
            key = ref.model.block(rep.key).key
            t = record.transforms[key]
            others = ", ".join(n for n in ref.model.names if n != rep.key)
            rot = ("" if t.sigma_rotation is None or not t.rotation_calibrated
                   else f", rotation 1-sigma {math.degrees(t.sigma_rotation):.4f} deg")
            say([f"Repaired {rep.key} from the {rep.samples} samples from sample {got.first} on ({others} held at "
                 f"{ref.where}'s values): translation [mm] "
                 + " ".join(f"{x * 1e3:.3f}" for x in rep.poses["XYZ".index(key)][:3, 3])
                 + f" +- {(t.sigma_translation or 0.0) * 1e3:.3f} mm{rot}"])
            written = True
    record.verify = verify_section(v)
    record.drift = drift_section(alarms, watch.stamps())
    if output is not None:
        try:
            if written:
                write_result_files(output, record)
            else:
                write_result(output, record)
        except OSError as exc:
            raise CalibrationError(f"cannot write {exc.filename or output}: {exc.strerror or exc}") from None
        say(["", f"Written: {'repaired result' if written else 'verification'} {output}"])
    return 0 if v.consistent else EXIT_NOT_CONSISTENT
