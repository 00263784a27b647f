"""``python -m paretochair.daemon`` is the ``paretochair`` command."""

from __future__ import annotations

import sys

from .cli import main

sys.exit(main())
