"""A controller that is a program of the user's (`hil soak --controller-cmd CMD`): started as
its own process group, so that a kill takes whatever it started with it; its output goes to a
file in the session's folder. It quacks like the multiprocessing.Process of our controller."""

from __future__ import annotations

import os
import shlex
import signal
import subprocess

from hil.errors import UserError

#: Placeholders of a controller command, filled from the session's bus spec and profile.
PLACEHOLDERS = ("bus", "interface", "port", "profile")


def controller_argv(cmd: str, bus: str, profile: str) -> list[str]:
    """The argv of ``cmd`` with {bus} (the spec, e.g. socketcan:vcan0 or
    udp_multicast:GROUP@PORT), {interface} (what follows the spec's kind: vcan0), {port} (the
    udp_multicast port, else empty) and {profile} (fd, classic) filled in; a one-line
    UserError for an empty command, an unknown placeholder or unbalanced quotes."""
    kind, _, rest = bus.partition(":")
    port = rest.rpartition("@")[2] if kind == "udp_multicast" and "@" in rest else ""
    values = {"bus": bus, "interface": rest, "port": port, "profile": profile}
    try:
        argv = [a.format(**values) for a in shlex.split(cmd)]
    except ValueError as exc:  # unbalanced quotes
        raise UserError(f"--controller-cmd {cmd!r}: {exc}") from None
    except (KeyError, IndexError) as exc:
        raise UserError(
            f"--controller-cmd {cmd!r}: unknown placeholder {exc}; accepted "
            + ", ".join("{" + p + "}" for p in PLACEHOLDERS)
        ) from None
    if not argv:
        raise UserError("--controller-cmd: empty; give the program and its arguments")
    return argv


class ExternalController:
    """One run of a controller program (its own session and process group)."""

    def __init__(self, argv: list[str], log_path: str) -> None:
        self.argv = argv
        self.log_path = log_path
        self._log = open(log_path, "wb")  # closed in join/kill
        try:
            self._p = subprocess.Popen(
                argv, stdout=self._log, stderr=subprocess.STDOUT, start_new_session=True
            )
        except OSError as exc:
            self._log.close()
            msg = f"--controller-cmd {argv[0]!r}: cannot start ({exc.strerror})"
            raise UserError(msg) from None
        self.pid = self._p.pid

    def is_alive(self) -> bool:
        return self._p.poll() is None

    @property
    def exitcode(self) -> int | None:
        return self._p.poll()

    def kill(self) -> None:
        """SIGKILL the program and everything in its process group."""
        try:
            os.killpg(self._p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self._p.wait(10)
        self._log.close()

    def join(self, timeout: float | None = None) -> None:
        try:
            self._p.wait(timeout)
        except subprocess.TimeoutExpired:
            return
        self._log.close()

    def output_tail(self, lines: int = 5) -> list[str]:
        """The last lines the program wrote (stdout and stderr)."""
        try:
            with open(self.log_path, "rb") as f:
                text = f.read()[-20000:].decode("utf-8", "replace")
        except OSError:
            return []
        return text.strip().splitlines()[-lines:]
