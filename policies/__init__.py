"""Policy representations, Pareto set files, the preference selector and MR-POMDP models.

This package imports nothing else of paretochair (DESIGN.md §1): the daemon, the simulator
and the evolution engine all build on it.
"""
