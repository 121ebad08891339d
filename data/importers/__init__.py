"""Importers of public UWB datasets into the recording format."""

from data.importers.hanyang import import_hanyang
from data.importers.kolakowski import import_kolakowski
from data.importers.labyrinth import import_labyrinth
from data.importers.mapped_csv import import_csv
from data.importers.rosbag import import_rosbag
from data.plugins import Registry

# Every importer by name; an installed package adds its own (data.plugins).
IMPORTERS = Registry(
    "epsnode.importers",
    {
        "labyrinth": import_labyrinth,
        "kolakowski": import_kolakowski,
        "hanyang": import_hanyang,
        "rosbag": import_rosbag,
        "csv": import_csv,
    },
)

__all__ = ["IMPORTERS", "import_csv", "import_hanyang", "import_kolakowski", "import_labyrinth", "import_rosbag"]
