"""The plant's errors, apart from the plant so that its helpers can raise and catch them."""

from __future__ import annotations


class PlantError(RuntimeError):
    """A problem with the plant's model or configuration."""


class PlantDiverged(RuntimeError):
    """The simulation became invalid (MuJoCo warning, non-finite state)."""


__all__ = ["PlantDiverged", "PlantError"]
