"""The composition root: configuration, control loop, safety, Zenoh, systemd and the CLI.

Only this package wires the others together (DESIGN.md §1).
"""
