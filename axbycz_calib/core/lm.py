"""The Levenberg-Marquardt driver of the weighted least-squares refinements.

Owns the damping and the stopping logic shared by the cell's joint refinement
(`cell._joint`) and the point tracker's (`points.point_refine`); each brings its own
parameterization as callables: its normal equations at a point (with H and g), the cost
there, the cost of a trial point judged with the weights of the point it starts from,
and the retraction of a step. (The pose solver's `refine.joint_refine` has a loop of its
own: it reuses H across steps and judges its last step by the cost alone.)

The damping: solve (H + lam diag(H)) step = -g, lam from 1e-6; a step that does not
lower the cost is retried with lam * 10 (given up above lam = 1e8), an accepted one
lowers lam by 10 (not below 1e-12). A step is undamped when lam <= 1e-4. Two ways to
stop, each for a step found undamped: ``final`` (size of the step, size of the previous
undamped step or None) ends at the stepped-to point without evaluating it; a step below
``tol`` (max-norm) ends after it is taken, and such a step is taken whatever the cost.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Generic, Protocol, TypeVar, cast

import numpy as np

from axbycz_calib.core.errors import ConvergenceError
from axbycz_calib.core.types import FloatArray

__all__ = ["Equations", "Minimum", "levenberg_marquardt"]


class Equations(Protocol):
    """Normal equations at one point: H (n x n) and g (n)."""

    @property
    def H(self) -> FloatArray: ...  # noqa: N802 - the normal matrix, as in the docs

    @property
    def g(self) -> FloatArray: ...


P = TypeVar("P")
N = TypeVar("N", bound=Equations)


@dataclass(frozen=True)
class Minimum(Generic[P, N]):
    """The point reached, the outer iterations, whether a stopping rule ended them, and the
    normal equations of the last point evaluated (the point before a ``final`` step)."""

    point: P
    iterations: int
    converged: bool
    equations: N


def levenberg_marquardt(
    point: P, equations: Callable[[P], N], cost: Callable[[N], float], judged: Callable[[N, N], float],
    retract: Callable[[P, FloatArray], P], what: str, max_iter: int,
    final: Callable[[float, float | None], bool] | None = None, tol: float = 0.0,
) -> Minimum[P, N]:
    """Minimize from `point` (see the module docstring). `judged(ne, ne_new)`: the cost at
    the trial point of ``ne_new`` with the weights of ``ne``'s; `what` names the refinement
    in the ConvergenceError raised when a step is not finite."""
    ne = equations(point)
    c = cost(ne)
    lam, it, prev = 1e-6, 0, None
    while it < max_iter:
        it += 1
        Hd = np.diag(np.diag(ne.H))
        while True:
            step = cast(FloatArray, np.linalg.solve(ne.H + lam * Hd, -ne.g))
            if not np.all(np.isfinite(step)):
                raise ConvergenceError(f"{what} produced non-finite values")
            size = float(np.abs(step).max())
            trial = retract(point, step)
            undamped = lam <= 1e-4
            if final is not None and undamped and final(size, prev):
                return Minimum(trial, it, True, ne)
            ne_n = equations(trial)
            c_n = judged(ne, ne_n)
            if c_n <= c or size < tol or lam > 1e8:
                break
            lam *= 10.0
        if c_n > c and size >= tol:
            break  # no descent direction: not converged
        point, ne, c = trial, ne_n, cost(ne_n)
        prev = size if undamped else None
        lam = max(lam * 0.1, 1e-12)
        if undamped and size < tol:
            return Minimum(point, it, True, ne)
    return Minimum(point, it, False, ne)
