"""The data path shared by the live node and the offline replay: parameters, pose inputs,
stream synchronization, capture policies, the crash-safe sample store, the conventions check
and the `Pipeline` that wires them. Imports only `core`.
"""
