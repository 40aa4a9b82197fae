"""The data path's solve of a cell: `calibrate_cell` with the settings' solver options.

Owns what the samples file of a cell and the settings give `core.cell.calibrate_cell`:
each robot's noise model (`cell_pairs.cell_noises`: A's the sensor robot's, B's and C's
the robot's own), RANSAC and seed of the params (`params.solver_kwargs`), ``min_samples``
per marker robot (a robot seen at fewer samples is named, the others solved), and the
rule that an unconverged joint solve is not a result.
"""

from __future__ import annotations

from axbycz_calib.core.cell import CellResult, calibrate_cell
from axbycz_calib.core.errors import DegenerateDataError
from axbycz_calib.data.cell_pairs import cell_noises
from axbycz_calib.data.cell_store import CellSamples
from axbycz_calib.data.params import Settings, solver_kwargs

__all__ = ["solve_cell"]


def solve_cell(cs: CellSamples, s: Settings) -> CellResult:
    """Solve every marker robot of ``cs`` at once; raises what `calibrate_cell` raises, and
    DegenerateDataError when the joint refinement did not converge."""
    kw = solver_kwargs(s)
    result = calibrate_cell(cs.A, cs.B, cs.C, cs.observed, noise=cell_noises(s, cs.names), robust=kw["robust"],
                            seed=kw["seed"], names=cs.names, min_samples=s.min_samples)
    if not result.converged:
        advice = ("move the robots to orientations differing by tens of degrees about different axes, then solve "
                  "again")
        raise DegenerateDataError(f"degenerate data: the cell's joint refinement did not converge "
                                  f"({result.iterations} iterations): not a result", advice)
    return result
