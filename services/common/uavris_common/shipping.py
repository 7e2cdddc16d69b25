"""Run files between worker hosts and the gateway's store, over one Zenoh queryable.

A worker host keeps its own data dir; the gateway serves every run's episodes,
metrics and checkpoints from its own (docs/fleet.md). So each node of a worker
(``UAVRIS_SHIP=1``, set by ``uavris worker``) runs a :class:`Shipper`: every
``interval_s`` it looks at the run folders of its runs and sends each finished file
that is new or changed since the gateway last acknowledged it, in chunks, as queries
on :data:`topics.STORE_FILES`. The gateway's :class:`FileReceiver` writes the chunks
to a temporary file, checks the whole file's SHA-256 against the one the shipper
announced, and only then renames it into place and acknowledges. Hence:

* **at least once**: a file is sent again until an acknowledgement arrives (a lost
  chunk, a gateway restart, a link down: the next scan starts the file over);
* **idempotent**: a file the store already holds with that hash is acknowledged at
  once, without its bytes;
* **nothing acknowledged is lost**: the store has it, renamed into place, before the
  acknowledgement leaves.

The gateway accepts files of a run's current attempt only (a stale attempt that
comes back after a link was down is told to give up). A run resumed on another
worker gets its checkpoints back from the store (``op: list`` / ``get``:
:meth:`Shipper.fetch_for`, a ``RunNode.before_start`` hook).

Frames: 4-byte big-endian header length, a JSON header, then the raw chunk.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import struct
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from . import topics
from .bus import Bus
from .retention import RECORD_NAME as RETENTION_FILE
from .retention import prune, read_record
from .settings import (
    CHECKPOINT_FILE,
    CONFIG_FILE,
    CURVE_FILE,
    METRICS_FILE,
    SIM_INFO_FILE,
    run_dir,
)
from .topics import validate_id

log = logging.getLogger(__name__)

CHUNK_BYTES = 512 * 1024  # one query each; zenoh fragments larger messages anyway
QUERY_TIMEOUT_S = 10.0
#: files of a run folder that travel, relative to it (nothing else is ever written)
_AGENT = "|".join(re.escape(n) for n in (METRICS_FILE, CHECKPOINT_FILE, CONFIG_FILE))
SHIPPED = re.compile(rf"(episodes/\d{{6}}\.mcap|sim/\d{{6}}\.npz|{_AGENT}"
                     rf"|{re.escape(SIM_INFO_FILE)}|{re.escape(CURVE_FILE)}"
                     rf"|{re.escape(RETENTION_FILE)})")
#: what a resumed run needs back, per node kind (episode files stay in the store); the
#: agent also takes the simulator's checkpoints, to see that its own has a partner
RESUME_FILES = {
    "sim": re.compile(rf"(sim/\d{{6}}\.npz|{re.escape(SIM_INFO_FILE)})"),
    "agent": re.compile(rf"(sim/\d{{6}}\.npz|{_AGENT})"),
}


class ShippingError(RuntimeError):
    """A store request was refused or not answered (the message says why)."""


def frame(header: dict[str, Any], data: bytes = b"") -> bytes:
    head = json.dumps(header, separators=(",", ":")).encode()
    return struct.pack(">I", len(head)) + head + data


def unframe(payload: bytes) -> tuple[dict[str, Any], bytes]:
    if len(payload) < 4:
        raise ValueError("frame shorter than its length prefix")
    (n,) = struct.unpack(">I", payload[:4])
    if n > len(payload) - 4:
        raise ValueError("frame header longer than the frame")
    header = json.loads(payload[4:4 + n])
    if not isinstance(header, dict):
        raise ValueError("frame header is not a JSON object")
    return header, payload[4 + n:]


def check_path(rel: object) -> str:
    """A run-relative path that may travel; ValueError otherwise (no ``..``, no other
    files: the pattern is the whole whitelist)."""
    if not isinstance(rel, str) or SHIPPED.fullmatch(rel) is None:
        raise ValueError(f"path {rel!r} is not a shipped run file")
    return rel


def sha256_of(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def run_files(folder: Path) -> list[str]:
    """The shipped files present in a run folder, sorted (episodes in order)."""
    out = []
    if not folder.is_dir():
        return out
    for path in folder.rglob("*"):
        rel = path.relative_to(folder).as_posix()
        if SHIPPED.fullmatch(rel) and path.is_file():
            out.append(rel)
    return sorted(out)


def _ask(bus: Bus, header: dict[str, Any], data: bytes = b"") -> list[tuple[dict, bytes]]:
    out = []
    for _key, payload in bus.query(topics.STORE_FILES, frame(header, data),
                                   timeout_s=QUERY_TIMEOUT_S):
        try:
            out.append(unframe(payload))
        except ValueError as exc:
            log.warning("bad store reply: %s", exc)
    return out


# --- node side -------------------------------------------------------------------------


class Shipper:
    """Ships the files of one node's runs to the gateway's store (see the module doc)."""

    def __init__(self, bus: Bus, data_dir: Path | str, kind: str, node_id: str, *,
                 interval_s: float = 0.5):
        self.bus = bus
        self.data_dir = Path(data_dir)
        self.kind = kind
        self.node_id = node_id
        self.interval_s = interval_s
        self._node: Any = None
        self._acked: dict[tuple[str, str], tuple[int, int]] = {}  # (run, path) -> (size, mtime)
        self._done: set[tuple[str, str]] = set()  # (run, attempt) fully shipped or refused
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True,
                                        name=f"{kind} shipper")
        self.shipped_files = 0
        self.shipped_bytes = 0

    def attach(self, node: Any) -> None:
        """Ship the runs of ``node`` (a RunNode) from now on."""
        self._node = node
        self._thread.start()

    def close(self) -> None:
        """One last scan (files of runs that just ended), then stop."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=30.0)
        self.scan()

    def _loop(self) -> None:
        while not self._stop.wait(self.interval_s):
            try:
                self.scan()
            except Exception:  # noqa: BLE001 - shipping retries; the node goes on
                log.warning("shipping scan failed", exc_info=True)

    def scan(self) -> None:
        node = self._node
        if node is None:
            return
        with node._lock:
            runs = [(w.run_id, w.assignment_id, w.active) for w in node.runs.values()]
        for run_id, attempt, active in runs:
            if (run_id, attempt) in self._done:
                continue
            clean = self.ship_run(run_id, attempt)
            if clean is None or (clean and not active):
                self._done.add((run_id, attempt))

    def ship_run(self, run_id: str, attempt: str) -> bool | None:
        """Ship what changed in one run folder: True when everything is acknowledged,
        False when something is left for the next scan, None when the store refused
        this attempt for good."""
        folder = run_dir(self.data_dir, run_id)
        clean = True
        present = run_files(folder)
        # files pruned by the run's episode retention: forget them (flat memory)
        keep = set(present)
        for key in [k for k in self._acked if k[0] == run_id and k[1] not in keep]:
            del self._acked[key]
        for rel in present:
            path = folder / rel
            try:
                st = path.stat()
            except FileNotFoundError:
                continue  # replaced meanwhile (a checkpoint pruned): the next scan sees it
            stamp = (st.st_size, st.st_mtime_ns)
            if self._acked.get((run_id, rel)) == stamp:
                continue
            try:
                self._ship_file(run_id, attempt, rel, path)
            except _Refused as exc:
                log.info("store refuses run %s attempt %s: %s", run_id, attempt, exc)
                return None
            except (ShippingError, OSError, RuntimeError) as exc:
                log.debug("run %s: %s not shipped yet: %s", run_id, rel, exc)
                clean = False
                continue
            self._acked[(run_id, rel)] = stamp
        return clean

    def _ship_file(self, run_id: str, attempt: str, rel: str, path: Path) -> None:
        data = path.read_bytes()  # one read: the hash and the bytes sent agree
        digest = hashlib.sha256(data).hexdigest()
        base = {"op": "put", "run_id": run_id, "assignment_id": attempt, "path": rel,
                "size": len(data), "sha256": digest, "node": f"{self.kind}/{self.node_id}"}
        offset = 0
        while True:
            chunk = data[offset:offset + CHUNK_BYTES]
            replies = _ask(self.bus, {**base, "offset": offset}, chunk)
            if not replies:
                raise ShippingError("no store answered")
            oks = [h for h, _ in replies if h.get("ok")]
            if not oks:
                first = replies[0][0]
                if first.get("final"):
                    raise _Refused(str(first.get("reason")))
                raise ShippingError(str(first.get("reason")))
            if all(h.get("have") for h in oks):
                break  # acknowledged: stored, hash checked
            offset += len(chunk)
            if offset >= len(data):
                raise ShippingError("last chunk sent but not acknowledged")
        self.shipped_files += 1
        self.shipped_bytes += len(data)

    def fetch_for(self, request: Any) -> None:
        """``RunNode.before_start``: a resumed run gets its checkpoints from the store
        when this host does not have them (it ran elsewhere before)."""
        if getattr(request, "resume", False) and request.run_id:
            fetch_run(self.bus, request.run_id, self.data_dir, RESUME_FILES[self.kind])
            check = getattr(self._node, "prepare_resume", None)
            if check is not None:  # e.g. the agent: a checkpoint without its sim partner
                check(request)


class _Refused(ShippingError):
    pass


def fetch_run(bus: Bus, run_id: str, data_dir: Path | str,
              wanted: re.Pattern = SHIPPED) -> list[str]:
    """Copy the store's ``wanted`` files of ``run_id`` that this data dir lacks (or has
    with another hash), each checked against its SHA-256 and renamed into place; the
    paths fetched. Nothing happens when no store answers (the run starts over)."""
    validate_id(run_id, "run_id")
    replies = _ask(bus, {"op": "list", "run_id": run_id})
    listing = next((h for h, _ in replies if h.get("ok")), None)
    if listing is None:
        return []
    folder = run_dir(data_dir, run_id)
    fetched = []
    # The store is the run's truth: a local file it does not hold is left over from an
    # attempt that was superseded (this host ran the run before): set it aside.
    held = {e.get("path") for e in listing.get("files", [])}
    for rel in run_files(folder):
        if wanted.fullmatch(rel) and rel not in held:
            path = folder / rel
            path.replace(path.with_name(path.name + ".superseded"))
            log.info("run %s: %s is not in the store: set aside", run_id, rel)
    for entry in listing.get("files", []):
        rel = check_path(entry.get("path"))
        if wanted.fullmatch(rel) is None:
            continue
        dest = folder / rel
        if dest.is_file() and sha256_of(dest) == entry.get("sha256"):
            continue
        data = bytearray()
        while len(data) < int(entry["size"]):
            got = _ask(bus, {"op": "get", "run_id": run_id, "path": rel,
                             "offset": len(data), "length": CHUNK_BYTES})
            ok = [(h, b) for h, b in got if h.get("ok")]
            if not ok or not ok[0][1]:
                raise ShippingError(f"store did not send {rel} of run {run_id}")
            data += ok[0][1]
        if hashlib.sha256(data).hexdigest() != entry.get("sha256"):
            raise ShippingError(f"{rel} of run {run_id}: hash mismatch")
        _write_atomic(dest, bytes(data), f".fetch{os.getpid()}")
        fetched.append(rel)
    if fetched:
        log.info("run %s: fetched %s from the store", run_id, ", ".join(fetched))
    return fetched


def _write_atomic(dest: Path, data: bytes, suffix: str) -> None:
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = dest.with_name(dest.name + suffix)
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, dest)


# --- gateway side ----------------------------------------------------------------------


class FileReceiver:
    """The store's end: ``handle(key, payload) -> bytes`` for a queryable on
    :data:`topics.STORE_FILES`.

    ``accept(run_id, assignment_id)`` returns None to take a file, or ``(reason, final)``
    to refuse it (``final``: the shipper gives this attempt up). ``on_stored(run_id,
    path)`` is called after a file is renamed into place.
    """

    def __init__(self, data_dir: Path | str,
                 accept: Callable[[str, str], tuple[str, bool] | None],
                 on_stored: Callable[[str, str], None] | None = None):
        self.data_dir = Path(data_dir)
        self.accept = accept
        self.on_stored = on_stored
        self._lock = threading.Lock()
        self._hashes: dict[Path, tuple[tuple[int, int], str]] = {}
        self.received_files = 0
        self.received_bytes = 0

    def _sha(self, path: Path) -> str | None:
        try:
            st = path.stat()
        except FileNotFoundError:
            return None
        stamp = (st.st_size, st.st_mtime_ns)
        with self._lock:
            cached = self._hashes.get(path)
        if cached is not None and cached[0] == stamp:
            return cached[1]
        digest = sha256_of(path)
        with self._lock:
            self._hashes[path] = (stamp, digest)
        return digest

    def handle(self, _key: str, payload: bytes) -> bytes:
        try:
            header, data = unframe(payload)
            op = header.get("op")
            run_id = validate_id(header.get("run_id"), "run_id")
            if op == "put":
                return self._put(run_id, header, data)
            if op == "list":
                return self._list(run_id)
            if op == "get":
                return self._get(run_id, header)
            raise ValueError(f"unknown op {op!r}")
        except (ValueError, KeyError, TypeError) as exc:
            return frame({"ok": False, "reason": f"bad store request: {exc}"})

    def _put(self, run_id: str, h: dict[str, Any], data: bytes) -> bytes:
        rel = check_path(h.get("path"))
        size, offset, digest = int(h["size"]), int(h["offset"]), str(h["sha256"])
        if re.fullmatch(r"[0-9a-f]{64}", digest) is None or size < 0 or offset < 0:
            raise ValueError("size, offset or sha256 malformed")
        refused = self.accept(run_id, validate_id(h.get("assignment_id"), "assignment_id"))
        if refused is not None:
            return frame({"ok": False, "reason": refused[0], "final": refused[1]})
        dest = run_dir(self.data_dir, run_id) / rel
        if offset == 0 and self._sha(dest) == digest:
            return frame({"ok": True, "have": True})
        part = dest.with_name(f"{dest.name}.{digest[:16]}.{os.getpid()}.ship")
        part.parent.mkdir(parents=True, exist_ok=True)
        with self._lock:
            if offset == 0:
                mode = "wb"
            elif part.is_file() and part.stat().st_size == offset:
                mode = "ab"
            else:
                return frame({"ok": False, "reason": f"chunk at {offset} out of order"})
            with open(part, mode) as f:
                f.write(data)
                written = f.tell()
                if written >= size:
                    f.flush()
                    os.fsync(f.fileno())
        if written < size:
            return frame({"ok": True, "have": False, "offset": written})
        got = sha256_of(part)
        if written != size or got != digest:
            part.unlink(missing_ok=True)
            return frame({"ok": False, "reason": f"{rel}: {written} bytes with hash {got}, "
                                                 f"announced {size} with {digest}"})
        os.replace(part, dest)
        self.received_files += 1
        self.received_bytes += size
        if rel.startswith("episodes/"):  # the store keeps what the worker keeps
            record = read_record(dest.parent.parent)
            if record is not None:
                prune(dest.parent, record.policy)
        if self.on_stored is not None:
            try:
                self.on_stored(run_id, rel)
            except Exception:  # noqa: BLE001 - stored anyway
                log.exception("on_stored failed")
        return frame({"ok": True, "have": True})

    def _list(self, run_id: str) -> bytes:
        folder = run_dir(self.data_dir, run_id)
        files = []
        for rel in run_files(folder):
            digest = self._sha(folder / rel)
            if digest is not None:
                files.append({"path": rel, "size": (folder / rel).stat().st_size,
                              "sha256": digest})
        return frame({"ok": True, "files": files})

    def _get(self, run_id: str, h: dict[str, Any]) -> bytes:
        rel = check_path(h.get("path"))
        offset, length = int(h.get("offset", 0)), min(int(h.get("length", CHUNK_BYTES)),
                                                      CHUNK_BYTES)
        path = run_dir(self.data_dir, run_id) / rel
        try:
            with open(path, "rb") as f:
                f.seek(max(offset, 0))
                data = f.read(max(length, 0))
        except FileNotFoundError:
            return frame({"ok": False, "reason": f"{rel} not in the store"})
        return frame({"ok": True}, data)
