"""The chair's CAN protocol (a DBC file), bus factory, decoding, validation, logging.

- :mod:`.protocol` loads ``chair.dbc`` (the single definition of every frame);
- :mod:`.messages` are the typed values, :mod:`.codec` maps them to payloads;
- :mod:`.e2e` is the CRC-8 / alive-counter protection and its receiver state machine;
- :mod:`.decoder` validates frames, :mod:`.receiver` keeps the latest values;
- :mod:`.writer` sends (the control loop's command writer among them);
- :mod:`.bus` opens python-can buses from a strict config, :mod:`.health` classifies
  error frames, :mod:`.canlog` records, replays and decodes log files.

This package imports nothing else of paretochair (DESIGN.md §1).
"""
