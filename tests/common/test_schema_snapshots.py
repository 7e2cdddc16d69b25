"""The wire format is pinned by committed JSON schema snapshots in tests/common/schemas/.

A failing test means the wire format changed. If that is intended, bump
``messages.SCHEMA_VERSION`` when old peers can no longer read the new messages, then
regenerate the snapshots with::

    UAVRIS_UPDATE_SNAPSHOTS=1 .venv/bin/python -m pytest tests/common/test_schema_snapshots.py
"""

import difflib
import json
import os
from pathlib import Path

import pytest

from uavris_common.messages import MODELS, json_schemas

SNAPSHOT_DIR = Path(__file__).parent / "schemas"
UPDATE = os.environ.get("UAVRIS_UPDATE_SNAPSHOTS") == "1"


def _render(schema: dict) -> str:
    return json.dumps(schema, indent=2, sort_keys=True) + "\n"


@pytest.mark.parametrize("name", sorted(MODELS))
def test_schema_matches_snapshot(name):
    current = _render(json_schemas()[name])
    path = SNAPSHOT_DIR / f"{name}.json"
    if UPDATE:
        SNAPSHOT_DIR.mkdir(exist_ok=True)
        path.write_text(current)
        return
    if not path.exists():
        pytest.fail(f"no snapshot {path}; create it with UAVRIS_UPDATE_SNAPSHOTS=1")
    committed = path.read_text()
    if committed != current:
        diff = "".join(difflib.unified_diff(committed.splitlines(True), current.splitlines(True),
                                            f"committed/{name}.json", f"current/{name}.json"))
        pytest.fail(f"wire format of {name} changed:\n{diff}\n"
                    "If intended: bump SCHEMA_VERSION if needed and rerun with "
                    "UAVRIS_UPDATE_SNAPSHOTS=1", pytrace=False)


def test_no_stale_snapshots():
    stale = {p.stem for p in SNAPSHOT_DIR.glob("*.json")} - set(MODELS)
    assert not stale, f"snapshots without a model: {sorted(stale)}"


def test_every_model_carries_version_and_kind():
    for name, schema in json_schemas().items():
        props = schema["properties"]
        assert props["schema_version"]["const"] == 1, name
        assert "const" in props["kind"], name
        assert schema["additionalProperties"] is False, name
