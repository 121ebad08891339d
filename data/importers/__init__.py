"""Importers of public UWB datasets into the recording format."""

from data.importers.kolakowski import import_kolakowski
from data.importers.labyrinth import import_labyrinth

IMPORTERS = {"labyrinth": import_labyrinth, "kolakowski": import_kolakowski}

__all__ = ["IMPORTERS", "import_kolakowski", "import_labyrinth"]
