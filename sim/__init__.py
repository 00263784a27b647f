"""The simulator: world files, the pymunk chair, the fast batched kernel, the shuttle-run
problem and the simulated chair as a CAN node. May use ``policies`` and ``drivers``.
"""
