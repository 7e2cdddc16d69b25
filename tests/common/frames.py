"""Test helpers: take a binary State/Action payload (framing v2, docs/protocol.md) apart
and put it back together, so tests can craft and tamper with headers.

The framing is restated here from the protocol document on purpose: if the codec
drifted from the documented layout, these tests would fail."""

from __future__ import annotations

import json
import struct

MAGIC = b"UVR2"
_LENS = struct.Struct("<II")


def split(payload: bytes) -> tuple[dict, bytes]:
    """``{"fields": {...}, "arrays": [...]}`` and the data bytes (after the alignment)."""
    assert payload[:4] == MAGIC
    flen, llen = _LENS.unpack_from(payload, 4)
    fields = json.loads(payload[12:12 + flen])
    layout = json.loads(payload[12 + flen:12 + flen + llen])
    data = 12 + flen + llen
    data += -data % 8
    return {"fields": fields, "arrays": layout}, bytes(payload[data:])


def frame(fields: bytes, layout: bytes, data: bytes = b"") -> bytes:
    """A v2 payload from raw segment bytes (which may be anything, for bad-input tests)."""
    head = MAGIC + _LENS.pack(len(fields), len(layout)) + fields + layout
    return head + b"\0" * (-len(head) % 8) + data


def join(header: dict, data: bytes = b"") -> bytes:
    """Inverse of :func:`split`, for an edited header."""
    return frame(json.dumps(header["fields"]).encode(), json.dumps(header["arrays"]).encode(),
                 data)
