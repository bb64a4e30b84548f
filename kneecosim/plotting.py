"""Small helpers shared by the reports' figures."""

from __future__ import annotations


def empty_panel(ax, text: str) -> None:
    """A grey note in the middle of an axes that has nothing to draw."""
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="0.4")
