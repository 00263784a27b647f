"""The chair's CAN protocol (a DBC file), bus factory, decoding, validation, logging.

This package imports nothing else of paretochair (DESIGN.md §1).
"""
