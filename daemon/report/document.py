"""``results.md``: sections of text, tables and figures, and the finiteness check.

Every number that goes into a table passes through :meth:`Document.number`, which
remembers it, so that the report can check at the end that none is NaN or infinite
(``--quick`` fails on one).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, SupportsFloat

import matplotlib

matplotlib.use("Agg")  # the report draws files, never windows (before pyplot loads)
import matplotlib.pyplot as plt


@dataclass
class Document:
    """The report being written, and the figures and numbers it holds."""

    out: Path
    """The report's directory (``results.md`` and the PNG files go there)."""
    lines: list[str] = field(default_factory=list)
    """Markdown lines so far."""
    figures: list[Path] = field(default_factory=list)
    """Every figure written."""
    numbers: list[tuple[str, float]] = field(default_factory=list)
    """(where, value) of every number put into the text or a table."""
    section: str = ""
    """The current section's heading (names a non-finite number's place)."""

    def heading(self, text: str, level: int = 2) -> None:
        """Start a section."""
        self.section = text
        self.lines += ["", "#" * level + " " + text, ""]

    def text(self, *paragraphs: str) -> None:
        """Paragraphs of text."""
        for p in paragraphs:
            self.lines += [p, ""]

    def number(self, value: SupportsFloat, fmt: str = ".3g", where: str = "") -> str:
        """``value`` formatted, remembered for the finiteness check."""
        v = float(value)
        self.numbers.append((f"{self.section}: {where}" if where else self.section, v))
        return format(v, fmt)

    def table(self, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> None:
        """A Markdown table (cells already formatted)."""
        self.lines.append("| " + " | ".join(header) + " |")
        self.lines.append("|" + "|".join("---" for _ in header) + "|")
        for row in rows:
            self.lines.append("| " + " | ".join(str(c) for c in row) + " |")
        self.lines.append("")

    def figure(self, fig: Any, name: str, caption: str) -> Path:
        """Save ``fig`` as ``NAME.png``, close it, and put it into the text with a caption."""
        path = self.out / f"{name}.png"
        fig.savefig(path, dpi=110, bbox_inches="tight")
        plt.close(fig)
        self.figures.append(path)
        self.lines += [f"![{caption}]({path.name})", "", f"*{caption}*", ""]
        return path

    def not_finite(self) -> list[str]:
        """Where each NaN or infinite number stands."""
        return [f"{where} = {v}" for where, v in self.numbers if not math.isfinite(v)]

    def missing_figures(self) -> list[Path]:
        """Figures that were announced but are not on disk (or empty)."""
        return [p for p in self.figures if not p.is_file() or p.stat().st_size == 0]

    def write(self) -> Path:
        """Write ``results.md``; its path."""
        path = self.out / "results.md"
        path.write_text("\n".join(self.lines).strip() + "\n", encoding="utf-8")
        return path


def subplots(*args: Any, **kwargs: Any) -> tuple[Any, Any]:
    """``plt.subplots`` on the Agg backend."""
    return plt.subplots(*args, **kwargs)
