"""The processes of ``uavris up``: start them, restart the ones that crash, stop them all.

* :class:`Child`: one OS process in its own session (the terminal's Ctrl-C reaches only
  the launcher, which stops the children in order), its output appended to a log file.
* :class:`Supervisor`: a child that exits on its own while the twin is up is started
  again after a back-off (1 s, doubling to 30 s; back to 1 s once it has run for a
  minute), with a log line each time; five quick crashes in a row give up (the twin then
  stops, with the child's last log lines). Restarts happen on the caller's thread: the
  launcher's main thread, which children's ``PR_SET_PDEATHSIG`` is tied to
  (``parent.py``).
* :func:`port_free`: whether a server could bind a TCP port now, asked the way the
  servers bind (``SO_REUSEADDR``), so the TIME-WAIT sockets a twin leaves behind for a
  minute after it stops do not count as "in use"; a listening socket does.
"""

from __future__ import annotations

import logging
import signal
import socket
import subprocess
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

GRACE_S = 10.0  # SIGTERM -> SIGKILL


class Child:
    """One child process (started at once); :meth:`respawn` starts it again."""

    def __init__(self, name: str, cmd: list[str], env: dict[str, str], log_path: Path,
                 *, restart: bool = True):
        self.name = name
        self.cmd = list(cmd)
        self.env = dict(env)
        self.log_path = Path(log_path)
        self.restart = restart  # whether a Supervisor starts it again after a crash
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        self.starts = 0
        self._log = None
        self.proc: subprocess.Popen = self._spawn()

    def _spawn(self) -> subprocess.Popen:
        if self._log is not None:
            self._log.close()
        self._log = open(self.log_path, "ab")  # noqa: SIM115 - closed in wait()/respawn()
        self.starts += 1
        return subprocess.Popen(self.cmd, env=self.env, stdout=self._log,
                                stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                start_new_session=True)

    def respawn(self) -> None:
        if self.alive:
            raise RuntimeError(f"{self.name} is still running (pid {self.proc.pid})")
        self.proc = self._spawn()

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    @property
    def exit_text(self) -> str:
        code = self.proc.returncode
        if code is None:
            return "running"
        if code < 0:
            try:
                return f"signal {signal.Signals(-code).name}"
            except ValueError:
                return f"signal {-code}"
        return f"exit code {code}"

    def terminate(self) -> None:
        if self.alive:
            self.proc.send_signal(signal.SIGTERM)

    def kill(self) -> None:
        """SIGKILL (crash tests): no cleanup of any kind in the child."""
        if self.alive:
            self.proc.kill()
            self.proc.wait(5.0)

    def wait(self, grace_s: float) -> int:
        try:
            return self.proc.wait(grace_s)
        except subprocess.TimeoutExpired:
            log.warning("%s did not stop within %.0f s: killing it", self.name, grace_s)
            self.proc.kill()
            return self.proc.wait(5.0)
        finally:
            if self._log is not None:
                self._log.close()

    def tail(self, lines: int = 15) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


@dataclass(frozen=True)
class RestartPolicy:
    first_delay_s: float = 1.0
    max_delay_s: float = 30.0
    stable_s: float = 60.0  # a child that ran this long counts as healthy again
    max_quick_crashes: int = 5  # crashes in a row, each before stable_s, then give up

    def delay(self, quick_crashes: int) -> float:
        return min(self.first_delay_s * 2 ** max(quick_crashes - 1, 0), self.max_delay_s)


class GaveUp(RuntimeError):
    """A child kept crashing: the message names it and ends with its last log lines."""


class Supervisor:
    """Children in start order; :meth:`poll` restarts those that crashed."""

    def __init__(self, policy: RestartPolicy | None = None,
                 say: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.policy = policy or RestartPolicy()
        self.say = say or (lambda text: log.warning("%s", text))
        self.clock = clock
        self.children: list[Child] = []
        self._due: dict[str, float] = {}  # name -> when to start it again
        self._quick: dict[str, int] = {}  # name -> quick crashes in a row
        self._started: dict[str, float] = {}  # name -> start time (on self.clock)
        self.restarts: dict[str, int] = {}

    def add(self, child: Child) -> Child:
        self.children.append(child)
        self._started[child.name] = self.clock()
        return child

    def poll(self) -> list[Child]:
        """Notice crashes and start due restarts; returns the children restarted now.
        Raises GaveUp when a child crashed too often in a row."""
        now = self.clock()
        restarted = []
        for child in self.children:
            if child.alive:
                continue
            if not child.restart:
                raise GaveUp(f"{child.name} exited ({child.exit_text}):\n{child.tail()}")
            if child.name not in self._due:
                ran_s = now - self._started[child.name]
                quick = 0 if ran_s >= self.policy.stable_s else self._quick.get(child.name, 0)
                quick += 1
                self._quick[child.name] = quick
                if quick > self.policy.max_quick_crashes:
                    raise GaveUp(f"{child.name} crashed {quick} times in a row, each within "
                                 f"{self.policy.stable_s:g} s of its start; giving up "
                                 f"({child.exit_text}):\n{child.tail()}")
                delay = self.policy.delay(quick)
                self._due[child.name] = now + delay
                self.say(f"{child.name} (pid {child.proc.pid}) exited ({child.exit_text}) "
                         f"after {ran_s:.1f} s; restarting it in {delay:g} s "
                         f"(log: {child.log_path})")
            if now >= self._due[child.name]:
                del self._due[child.name]
                child.respawn()
                self._started[child.name] = self.clock()
                self.restarts[child.name] = self.restarts.get(child.name, 0) + 1
                self.say(f"{child.name} restarted (pid {child.proc.pid}, restart "
                         f"{self.restarts[child.name]})")
                restarted.append(child)
        return restarted

    def stop_all(self, grace_s: float = GRACE_S) -> None:
        stop_children(self.children, grace_s)


def stop_children(children: list[Child], grace_s: float = GRACE_S) -> None:
    """SIGTERM every child (last started first), then SIGKILL those still alive; the
    router last, so that the nodes' final Status still gets out."""
    for child in reversed(children):
        if child.name != "router":
            child.terminate()
    for child in reversed(children):
        if child.name != "router":
            child.wait(grace_s)
    for child in children:
        if child.name == "router":
            child.terminate()
            child.wait(grace_s)


def port_free(host: str, port: int) -> bool:
    """Whether a server could listen on ``host:port`` now (see the module docstring)."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host.strip("[]"), port))
            s.listen(1)
        except OSError:
            return False
    return True


def wait_port(host: str, port: int, child: Child, timeout_s: float) -> None:
    """Until something listens on ``host:port``; RuntimeError if ``child`` exits first."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if not child.alive:
            raise RuntimeError(f"{child.name} exited ({child.proc.returncode}):\n"
                               f"{child.tail()}")
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        with socket.socket(family) as s:
            s.settimeout(0.2)
            if s.connect_ex((host.strip("[]"), port)) == 0:
                return
        time.sleep(0.05)
    raise RuntimeError(f"{child.name} not listening on {host}:{port} after {timeout_s:g} s")
