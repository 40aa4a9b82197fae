"""Simulation: PUMA 560 kinematics (`puma`) and the paper's sample protocol (`paper`); the
time-series streams simulator -- what defines a recording (`settings`), the streams
(`streams`), writing them to a bag (`recording`) and the ground-truth file (`truth`).
Imports `core`, `data` and `io`; never `ros`.
"""
