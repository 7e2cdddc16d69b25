"""Hosts on one machine: Linux network namespaces joined by veth links (needs root).

``Lab`` makes a hub namespace (the gateway's host) and spoke namespaces (worker hosts),
each spoke joined to the hub by one veth pair on its own /24 (hub .1, spoke .2); every
namespace has its loopback up. Processes run in a namespace through ``ip netns exec``
(which execs: the child's pid is the process itself). ``Lab.http`` talks to a server
bound to 127.0.0.1 inside a namespace from a thread that entered it (``setns``).
``close`` deletes the namespaces, and with them their veth links; it is safe to call
after a partial ``create``.
"""

from __future__ import annotations

import concurrent.futures as cf
import ctypes
import ctypes.util
import os
import secrets
import shutil
import subprocess

CLONE_NEWNET = 0x40000000


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


def can_make_namespaces() -> str | None:
    """None when namespaces can be made here, else why not (the skip reason)."""
    if os.geteuid() != 0:
        return "network namespaces need root (ip netns add)"
    if shutil.which("ip") is None:
        return "iproute2's ip command is missing"
    probe = f"uvrprobe{secrets.token_hex(3)}"
    try:
        _ip("netns", "add", probe)
    except (subprocess.CalledProcessError, OSError) as exc:
        return f"ip netns add failed: {getattr(exc, 'stderr', exc)}"
    _ip("netns", "del", probe)
    return None


class Lab:
    def __init__(self, spokes: list[str], subnet: str = "10.251"):
        tag = secrets.token_hex(2)
        self.hub = f"uvr{tag}gw"
        self.spokes = {name: f"uvr{tag}{name}" for name in spokes}
        self.subnet = subnet
        self.links: dict[str, tuple[str, str]] = {}  # spoke -> (hub end, spoke end)
        self.made: list[str] = []
        self._pool: cf.ThreadPoolExecutor | None = None

    def hub_ip(self, spoke: str) -> str:
        return f"{self.subnet}.{list(self.spokes).index(spoke) + 1}.1"

    def spoke_ip(self, spoke: str) -> str:
        return f"{self.subnet}.{list(self.spokes).index(spoke) + 1}.2"

    def create(self) -> None:
        for ns in (self.hub, *self.spokes.values()):
            _ip("netns", "add", ns)
            self.made.append(ns)
            _ip("-n", ns, "link", "set", "lo", "up")
        for i, (name, ns) in enumerate(self.spokes.items(), start=1):
            hub_end, spoke_end = f"{self.hub[:9]}h{i}", f"{self.hub[:9]}s{i}"
            _ip("link", "add", hub_end, "netns", self.hub, "type", "veth", "peer", "name",
                spoke_end, "netns", ns)
            self.links[name] = (hub_end, spoke_end)
            _ip("-n", self.hub, "addr", "add", f"{self.hub_ip(name)}/24", "dev", hub_end)
            _ip("-n", ns, "addr", "add", f"{self.spoke_ip(name)}/24", "dev", spoke_end)
            _ip("-n", self.hub, "link", "set", hub_end, "up")
            _ip("-n", ns, "link", "set", spoke_end, "up")

    def exec_prefix(self, ns: str) -> list[str]:
        return ["ip", "netns", "exec", ns]

    def set_link(self, spoke: str, up: bool) -> None:
        """The spoke's end of its link to the hub, down (cut off) or up again."""
        _ip("-n", self.spokes[spoke], "link", "set", self.links[spoke][1],
            "up" if up else "down")

    def http(self, fn, *args, **kwargs):
        """``fn(*args, **kwargs)`` on a thread inside the hub namespace (its sockets are
        the hub's: 127.0.0.1 there is the gateway)."""
        if self._pool is None:
            libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
            hub = self.hub

            def enter() -> None:
                fd = os.open(f"/var/run/netns/{hub}", os.O_RDONLY)
                try:
                    if libc.setns(fd, CLONE_NEWNET) != 0:
                        raise OSError(ctypes.get_errno(), "setns failed")
                finally:
                    os.close(fd)
            self._pool = cf.ThreadPoolExecutor(1, initializer=enter)
        return self._pool.submit(fn, *args, **kwargs).result()

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None
        for ns in reversed(self.made):
            # whatever still runs in there (e.g. the nodes of a killed worker) goes first
            try:
                pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True,
                                      text=True, timeout=10).stdout.split()
            except (OSError, subprocess.SubprocessError):
                pids = []
            for pid in pids:
                try:
                    os.kill(int(pid), 9)
                except (ProcessLookupError, ValueError):
                    pass
            try:
                _ip("netns", "del", ns)
            except subprocess.CalledProcessError:
                pass
        self.made.clear()
