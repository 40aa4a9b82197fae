"""Simulation: PUMA 560 kinematics and the paper's sample protocol, the time-series streams
simulator and its truth file. Imports `core`, `data` and `io`; never `ros`.
"""
