"""The one libsumo simulation of a process: who holds it, how it starts and stops, what its errors say.

libsumo runs at most one simulation per process, and a second ``libsumo.start`` silently replaces
the first. :class:`SumoSession` makes that explicit: a session is started lazily by its owner, a
second live session in the same process is refused with a :class:`SumoSimulationError` that says
what to do instead, ``close`` always releases the simulation, and every failing SUMO call is
re-raised as a :class:`SumoSimulationError` that quotes SUMO's own error log and the simulation
state the caller describes.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
import weakref
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

_HOLDER: weakref.ref | None = None  # the session that holds this process's simulation


class SumoSimulationError(RuntimeError):
    """A SUMO simulation could not be started, or a SUMO call failed; the message names the state."""


def _libsumo() -> Any:
    try:
        import libsumo
    except ImportError as exc:  # pragma: no cover - libsumo is a dependency
        raise SumoSimulationError("libsumo is not installed: `pip install libsumo`") from exc
    return libsumo


def _sumo_exceptions() -> tuple[type[BaseException], ...]:
    ls = _libsumo()
    return (ls.TraCIException, ls.FatalTraCIError)


class SumoSession:
    """This process's SUMO simulation, started lazily and released by :meth:`close`.

    Args:
        args: SUMO command-line options (without the program name), e.g. ``["-n", "a.net.xml"]``.
        describe: returns a one-line description of the simulation state, quoted in every error.

    Keyword Args:
        owner: a name for error messages (e.g. ``"IntersectionEnv(num_envs=16)"``).

    Examples:
        >>> session = SumoSession(["-n", "missing.net.xml"], lambda: "no vehicles", owner="doc")
        >>> session.started
        False
        >>> session.close()  # closing a session that never started is fine
    """

    def __init__(
        self, args: Sequence[str], describe: Callable[[], str], *, owner: str = "SumoSession"
    ) -> None:
        self.args = list(args)
        self.describe = describe
        self.owner = owner
        self.started = False
        self._log_dir: Path | None = None

    # -- holding the process's one simulation ------------------------------------------------------------
    @staticmethod
    def holder() -> SumoSession | None:
        """The live session that holds this process's simulation, if any."""
        return None if _HOLDER is None else _HOLDER()

    def start(self) -> None:
        """Start the simulation (no-op when this session already runs it).

        Raises:
            SumoSimulationError: another session of this process runs a simulation, libsumo was started
                by someone else, or SUMO refused the options (the message quotes SUMO's error log).
        """
        global _HOLDER
        if self.started:
            return
        ls = _libsumo()
        other = self.holder()
        if other is not None and other is not self:
            raise SumoSimulationError(
                f"{self.owner} cannot start a SUMO simulation: {other.owner} already runs one in this process, "
                "and libsumo allows only one simulation per process. Close it first (env.close()), use one "
                "environment with more copies (num_envs), or run several environments in separate processes "
                "(torchrl.envs.ParallelEnv with a plain callable that builds the environment)."
            )
        if ls.isLoaded():
            if other is None and _HOLDER is not None:
                # the previous holder was garbage-collected without closing: release its simulation
                with contextlib.suppress(*_sumo_exceptions()):
                    ls.close()
            else:
                raise SumoSimulationError(
                    f"{self.owner} cannot start a SUMO simulation: libsumo already runs one in this process "
                    "that was not started by torchrl_htse; call libsumo.close() first (libsumo allows only one "
                    "simulation per process)."
                )
        self._log_dir = Path(tempfile.mkdtemp(prefix="torchrl_htse_sumo_log_"))
        log = self._log_dir / "error.log"
        try:
            ls.start(["sumo", *self.args, "--error-log", str(log)])
        except _sumo_exceptions() as exc:
            message = self._sumo_log() or str(exc)
            with contextlib.suppress(*_sumo_exceptions()):
                ls.close()
            self._remove_log()
            raise SumoSimulationError(f"SUMO could not start for {self.owner}: {message}") from exc
        self.started = True
        _HOLDER = weakref.ref(self)

    def close(self) -> None:
        """Release the simulation. Safe to call twice, or on a session that never started."""
        global _HOLDER
        if self.started:
            self.started = False
            if self.holder() is self:
                _HOLDER = None
            with contextlib.suppress(*_sumo_exceptions()):
                _libsumo().close()
        self._remove_log()

    def __del__(self) -> None:
        with contextlib.suppress(Exception):
            self.close()

    # -- errors ----------------------------------------------------------------------------------------
    @contextlib.contextmanager
    def calls(self, what: str) -> Iterator[Any]:
        """Context for SUMO calls: yields ``libsumo``; a failing call becomes a :class:`SumoSimulationError`.

        The error says ``what`` was being done, the state from ``describe()``, and SUMO's message.
        """
        try:
            yield _libsumo()
        except _sumo_exceptions() as exc:
            details = self._sumo_log() or str(exc)
            try:
                state = self.describe()
            except Exception as describe_exc:  # the state may be unreadable after a fatal error
                state = f"state unavailable ({describe_exc})"
            raise SumoSimulationError(
                f"SUMO failed in {self.owner} while {what} ({state}): {details}"
            ) from exc

    def _sumo_log(self) -> str:
        if self._log_dir is None:
            return ""
        log = self._log_dir / "error.log"
        try:
            lines = [line.strip() for line in log.read_text().splitlines() if line.strip()]
        except OSError:
            return ""
        return " | ".join(lines[-5:])

    def _remove_log(self) -> None:
        if self._log_dir is not None:
            shutil.rmtree(self._log_dir, ignore_errors=True)
            self._log_dir = None
