"""NSGA2-LS, the offline engine that evolves Pareto sets (paper §2.4, DESIGN.md §3).

The engine only knows the :class:`~paretochair.policies.evolve.problem.Problem`
protocol; concrete problems (MR-POMDPs here, the shuttle-run in ``sim/``) are handed
to it by the composition root.
"""
