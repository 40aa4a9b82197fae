"""The math layer: SE(3) helpers, input validation, the paper's closed form, the joint
maximum-likelihood solver, RANSAC, cross-validation and the baselines. numpy and scipy only;
imports nothing else from the package.
"""
