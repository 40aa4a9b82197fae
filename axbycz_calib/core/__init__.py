"""The math layer: numpy and scipy only; imports nothing else from the package.

Modules, each importing only those above it:

    errors, types, batch   the exceptions; array type names; sample blocks
    lie                    SO(3) / SE(3) helpers
    validate               pose-array input checks
    closed_form            closed-form initial rotations (eq. 4-18, Appendix A)
    observability          Lemmas 1-5 as checks; the stacked F~ and J~ (eq. 31-45)
    residuals              noise model, residuals, their covariances and Jacobian
    refine                 the paper's refinement (eq. 25-45) and the joint LM on SE(3)
    fit                    one solve on given samples; quick_fit
    ransac                 RANSAC outlier rejection (Section IV-B)
    solver                 `calibrate`, the front end
    cell_model             a cell's stacked residuals (K marker robots), normal equations, bound
    cell                   `calibrate_cell`: one solve for a sensor robot and K marker robots
    crossval               k-fold cross-validation (Section IV-C)
    baselines              the paper's non-simultaneous baselines (Section II-B)
"""
