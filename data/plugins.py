"""Registries that a user's installed package extends, through package entry points.

A package declares, in its own ``pyproject.toml``::

    [project.entry-points."epsnode.policies"]
    floor = "my_package.floor:FloorPolicy"

and after ``pip install`` the name is in ``epsnode``'s registry - its ``--help``, its checks, its
runs - without an edit here. The groups: ``epsnode.motion_models`` (a factory given the
constant-velocity noise, as ``localization.models.MOTIONS``), ``epsnode.policies`` (a factory of a
policy, as ``localization.policies.POLICIES``), ``epsnode.scorers`` (a factory of a range scorer, as
``localization.ranges.SCORERS``) and ``epsnode.importers`` (an import function, as
``data.importers.IMPORTERS``). The entry points are read once, at the registry's first use, so a
plugin module may itself import the module whose registry it joins.
"""

from __future__ import annotations

from collections.abc import Iterator, MutableMapping
from importlib.metadata import entry_points
from typing import TypeVar

from data.errors import UserError

V = TypeVar("V")

GROUPS = ("epsnode.motion_models", "epsnode.policies", "epsnode.scorers", "epsnode.importers")


class Registry(MutableMapping[str, V]):
    """Built-in entries by name, and those of the installed packages' entry points in ``group``
    (loaded at first use; a plugin may not take a built-in's name). Code may also add an entry
    itself (``POLICIES["floor"] = Floor``), as CONTRIBUTING.md shows."""

    def __init__(self, group: str, builtin: dict[str, V]):
        self.group = group
        self._entries = dict(builtin)
        self._builtin = set(builtin)
        self._loaded = False

    def _all(self) -> dict[str, V]:
        if not self._loaded:
            self._loaded = True
            for ep in entry_points(group=self.group):
                where = f"entry point '{ep.name} = {ep.value}' of group {self.group}"
                if ep.dist is not None:
                    where += f" (package {ep.dist.name})"
                if ep.name in self._builtin:
                    raise UserError(f"{where}: '{ep.name}' is built in; a plugin needs a name of its own")
                try:
                    self._entries[ep.name] = ep.load()
                except Exception as e:  # a plugin's own fault, named as such
                    raise UserError(f"{where} failed to load: {type(e).__name__}: {e}") from None
        return self._entries

    def __getitem__(self, name: str) -> V:
        return self._all()[name]

    def __setitem__(self, name: str, value: V) -> None:
        self._all()[name] = value

    def __delitem__(self, name: str) -> None:
        del self._all()[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._all())

    def __len__(self) -> int:
        return len(self._all())

    def __repr__(self) -> str:
        return f"Registry({self.group!r}, {list(self._all())})"
