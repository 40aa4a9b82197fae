"""Command-line programs: offline replay, the simulator CLI, the paper benchmark, the demo.
The top layer: may import every other one; nothing imports it.
"""
