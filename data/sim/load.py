"""Scenarios by name: a built-in one, a file, or a generated room - the one place that knows all three."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from data.sim.generate import generated_document
from data.sim.scenario import Scenario, build_scenario, read_document, resolve

GENERATED = "generate:"


def load_scenario(name_or_path: str | Path) -> Scenario:
    """Load and validate a scenario - built in, a file, or a generated room (``generate:SEED`` for
    its nominal map, ``generate:SEED:K`` for its K-th changed map; ``data.sim.generate``); raise
    :class:`ScenarioError` naming the file and key."""
    if str(name_or_path).startswith(GENERATED):
        name = str(name_or_path)
        doc = generated_document(name)
        digest = hashlib.sha256(json.dumps(doc, sort_keys=True).encode()).hexdigest()[:16]
        return build_scenario(doc, name, name, digest=digest)
    path = resolve(name_or_path)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:16]
    return build_scenario(read_document(path), path.name, str(path), path.stem, digest)
