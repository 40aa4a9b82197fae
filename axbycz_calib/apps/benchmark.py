"""The paper benchmark: Table V, Figs. 3-5 and 9, the Cramér-Rao bound, timing, real data.

Console script ``axbycz_benchmark`` (also ``python -m axbycz_calib.apps.benchmark``)::

    axbycz_benchmark --out DIR [--quick] [--trials N] [--seed S] [--sections a,b,...]

writes DIR/benchmark.md (markdown tables), DIR/benchmark.json (every number) and PNG plots.
All simulated data come from `axbycz_calib.sim.paper` (the authors' protocol of Section III:
PUMA 560 poses, Table I truth, Table II noise); errors are eq. (69)-(70):
theta(R_hat R_true^-1) in deg and |t_hat - t_true| in mm. Timing is printed and recorded,
never asserted. Each trial draws its data from its own seed (seed, section, m, level,
trial), so methods are compared on identical data and a run is reproducible.

Sections (``--sections``, default all): table5, curves, convergence, crb, timing, ransac,
nao (`apps.bench_paper`, `apps.bench_practice`; the trial loop and the configuration are
`apps.bench_trials`), offset (comanipulation with the tracker's time offset
estimated, `apps.bench_offset`), guidance (the time per capture and the samples
following the hint saves, `apps.bench_guidance`), point (a tracker that measures a point:
`calibrate_points` against its bound and the full-pose solve, `apps.bench_points`), cell
(three robots in one solve against the pairwise chain, `apps.bench_cell`), drift (the drift
watch's detection delays and run length, the verification, the repair, `apps.bench_drift`;
a point tracker's rows: `apps.bench_drift_points`),
reference (`calibrate` against a plain numpy implementation of the paper's method: CPU time
at m = 100 and 10 000, Cramér-Rao ratios, `apps.bench_reference`).
The real-data section reads ../shared/data/nao (GPL data: read at run time only, never
copied) and is skipped with a note when the folder is missing.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from axbycz_calib.apps import (
    bench_cell,
    bench_drift_points,
    bench_guidance,
    bench_offset,
    bench_paper,
    bench_points,
    bench_practice,
    bench_reference,
)
from axbycz_calib.apps.bench_trials import NAO_DIR, SECTIONS, Config, _log

__all__ = ["run", "main"]


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


# --------------------------------------------------------------------------------------
# Driver
# --------------------------------------------------------------------------------------
#: Every section as (cfg, cache of shared trials, output folder) -> (figures, markdown).
_SECTIONS: dict[str, Callable[[Config, dict, Path], tuple[dict, str]]] = {
    "table5": lambda cfg, cache, out: bench_paper.section_table5(cfg, cache),
    "curves": bench_paper.section_curves,
    "convergence": lambda cfg, cache, out: bench_paper.section_convergence(cfg, out),
    "crb": lambda cfg, cache, out: bench_paper.section_crb(cfg),
    "timing": lambda cfg, cache, out: bench_practice.section_timing(cfg, out),
    "ransac": lambda cfg, cache, out: bench_practice.section_ransac(cfg),
    "nao": lambda cfg, cache, out: bench_practice.section_nao(cfg),
    "offset": bench_offset.section_offset,
    "guidance": bench_guidance.section_guidance,
    "point": bench_points.section_point,
    "cell": lambda cfg, cache, out: bench_cell.section_cell(cfg),
    "drift": lambda cfg, cache, out: bench_drift_points.section_drift(cfg),
    "reference": lambda cfg, cache, out: bench_reference.section_reference(cfg),
}


def run(cfg: Config, out: Path) -> dict[str, Any]:
    """Run the selected sections, write benchmark.md / benchmark.json / PNGs into out."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    results: dict[str, Any] = {"config": asdict(cfg)}
    md = [
        "# axbycz_calib benchmark" + (" (quick)" if cfg.quick else ""),
        "",
        f"Seed {cfg.seed}; simulation: the authors' protocol (PUMA 560 poses around main.m's standard "
        "configurations, Table I truth, Table II uniform noise) unless stated. Errors: eq. (69)-(70), deg and mm.",
        "",
    ]
    cache: dict = {}
    for name in cfg.sections:
        ts = time.perf_counter()
        if name not in SECTIONS:
            raise ValueError(f"unknown section {name!r}; choose from {', '.join(SECTIONS)}")
        r, text = _SECTIONS[name](cfg, cache, out)
        results[name] = r
        md += [text, ""]
        _log(text)
        _log(f"[{name}] done in {time.perf_counter() - ts:.1f} s\n")
        # Written after every section so a long run leaves partial results behind.
        (out / "benchmark.json").write_text(json.dumps(_jsonable(results), indent=1))
        (out / "benchmark.md").write_text("\n".join(md) + "\n")
    results["seconds"] = time.perf_counter() - t0
    md.append(f"Total time: {results['seconds']:.1f} s")
    (out / "benchmark.json").write_text(json.dumps(_jsonable(results), indent=1))
    (out / "benchmark.md").write_text("\n".join(md) + "\n")
    _log(f"wrote {out / 'benchmark.md'}, {out / 'benchmark.json'} ({results['seconds']:.1f} s)")
    return results


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="axbycz_benchmark", description=__doc__.split("\n")[0])
    p.add_argument("--out", required=True, type=Path, help="output folder (created)")
    p.add_argument("--quick", action="store_true", help="small sizes: finishes in under a minute")
    p.add_argument("--trials", type=int, default=None, help="trials per setting (default 500, quick 10)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sections", default=",".join(SECTIONS), help="comma-separated subset of: " + ", ".join(SECTIONS))
    p.add_argument("--curve-ms", default=None, help="comma-separated m values for Figs. 3-5")
    p.add_argument("--timing-ms", default=None, help="comma-separated m values for the timing section")
    p.add_argument("--nao-dir", default=None, help=f"folder of the NAO .mat files (default {NAO_DIR})")
    a = p.parse_args(argv)
    if a.trials is not None and a.trials < 1:
        p.error("--trials must be >= 1")
    cfg = Config.quick_config(a.trials, a.seed) if a.quick else Config.full(a.trials, a.seed)
    sections = tuple(s.strip() for s in a.sections.split(",") if s.strip())
    bad = [s for s in sections if s not in SECTIONS]
    if bad:
        p.error(f"unknown section(s) {', '.join(bad)}; choose from {', '.join(SECTIONS)}")
    cfg.sections = sections
    if a.nao_dir:
        cfg.nao_dir = a.nao_dir
    try:
        if a.curve_ms:
            cfg.curve_ms = tuple(int(x) for x in a.curve_ms.split(","))
        if a.timing_ms:
            cfg.timing_ms = tuple(int(x) for x in a.timing_ms.split(","))
    except ValueError:
        p.error("--curve-ms / --timing-ms take comma-separated integers")
    run(cfg, a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
