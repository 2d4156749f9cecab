"""The plant presets' names and one-line descriptions: the one table the command line, the
campaign loader and :class:`testbed.plant.Plant` read (here, apart from the plant, so that
reading them imports no MuJoCo)."""

from __future__ import annotations

PLANT_PRESETS = {
    "sav": "identified tyres, servo and motor dynamics",
    "ideal": "MuJoCo friction, no delays",
}
DEFAULT_PLANT = "sav"


def plant_help() -> str:
    """The --plant option's help: each preset and what it is, the default marked."""
    return "; ".join(f"{n}: {d}{' (default)' if n == DEFAULT_PLANT else ''}"
                     for n, d in PLANT_PRESETS.items())


__all__ = ["DEFAULT_PLANT", "PLANT_PRESETS", "plant_help"]
