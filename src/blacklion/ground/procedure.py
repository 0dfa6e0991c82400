"""The procedure API: mission procedures in plain Python, the same for every ground backend.

A procedure file (``ground/procedures/*.py``) defines ``def procedure(ground, **params)``; the
ground node loads it with ``load_procedure(path)`` and calls it with its backend, a ``Ground``:

- ``HeadlessGround`` (``blacklion.ground.headless``, the ``ground_station`` node): the command
  side from ``blacklion.ground.mdb``, telemetry decoded by space-packet-parser, sim time from the
  node's AsyncRouter;
- ``YamcsGround`` (``blacklion.ground.yamcs_ground``): the same calls on ``yamcs-client``.

The interface (keep it exactly; both backends implement it)::

    ground.now_s() -> float            # sim time, seconds since the run started
    ground.send(command, **args)       # validated against the MDB first; raises CommandRefused
    ground.wait(seconds)               # in sim time
    ground.wait_until(t_s)             # in sim time (seconds since the run started)
    ground.value(parameter)            # latest telemetry value; None before any
    ground.wait_for(parameter, predicate, timeout_s)   # sim-time timeout; returns the value;
                                                       # raises ProcedureTimeout
    ground.log(text)

Parameter names are ``"<PACKET>.<field>"`` (``"ADCS_HK.att_lock"``), array elements
``"<PACKET>.<field>[i]"`` (``"ADCS_HK.sigma_est[2]"``), the secondary header's time as
``"<PACKET>.seconds"`` / ``"<PACKET>.subseconds"``; each backend maps them to its XTCE names
(``blacklion.ground.xtce.telemetry_names``). Values are engineering values: ``int`` for integer
fields, ``float`` for floating-point ones, the label (``"MONITOR"``) for enumerated ones.
Command arguments take the same: an enumerated argument by label (or its number).

Time is sim time everywhere: a procedure waits in sim time, so it issues its commands at the same
tick on every run of a scenario (with a lock-step node) whatever the machine's speed.
"""

from __future__ import annotations

import abc
import importlib.util
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any


class ProcedureError(Exception):
    """A procedure file that cannot be loaded, or a procedure that failed."""


class ProcedureTimeout(ProcedureError):
    """``wait_for`` saw no telemetry value that satisfies its predicate within its timeout."""


class CommandRefused(ProcedureError):
    """A telecommand refused before it was sent: unknown command, unknown or missing argument,
    argument out of range or not in the enumeration. The message names the command, the
    argument and what is allowed."""

    def __init__(self, message: str, command: str = "", argument: str = ""):
        super().__init__(message)
        self.command = command
        self.argument = argument


class UnknownParameter(ProcedureError, KeyError):
    """``value``/``wait_for`` asked for a telemetry parameter the mission database lacks."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class Ground(abc.ABC):
    """What a procedure sees of the ground system. ``wait`` and ``wait_for`` are built on
    ``wait_until`` and ``value`` (polling once per ``poll_s`` of sim time); a backend may
    override them."""

    #: sim-time polling interval of ``wait_for``, s (a backend sets it to its tick)
    poll_s: float = 0.1

    @abc.abstractmethod
    def now_s(self) -> float:
        """Sim time, seconds since the run started."""

    @abc.abstractmethod
    def send(self, command: str, **args) -> None:
        """Encode and send a telecommand; raises CommandRefused (nothing sent) when the mission
        database refuses it."""

    @abc.abstractmethod
    def wait_until(self, t_s: float) -> None:
        """Block until sim time reaches ``t_s``; returns at once if it already has. Raises
        ProcedureError if the run ends first."""

    @abc.abstractmethod
    def value(self, parameter: str) -> Any:
        """The latest value of a telemetry parameter, None before any; UnknownParameter (a
        KeyError) names an unknown parameter."""

    @abc.abstractmethod
    def log(self, text: str) -> None:
        """A line of the procedure's progress (time-stamped by the backend)."""

    def wait(self, seconds: float) -> None:
        self.wait_until(self.now_s() + seconds)

    def wait_for(self, parameter: str, predicate: Callable[[Any], bool], timeout_s: float) -> Any:
        """Wait until ``predicate(value)`` holds for the latest value of ``parameter`` (values
        of None are not passed to it); returns that value. Raises ProcedureTimeout after
        ``timeout_s`` of sim time, naming the parameter and its last value."""
        deadline = self.now_s() + timeout_s
        while True:
            v = self.value(parameter)
            if v is not None and predicate(v):
                return v
            now = self.now_s()
            if now >= deadline - 1e-9:
                raise ProcedureTimeout(
                    f"{parameter}: condition not met within {timeout_s:g} s of sim time "
                    f"(t = {now:.3f} s, last value {v!r})"
                )
            self.wait_until(min(deadline, now + self.poll_s))


def load_procedure(path: str | os.PathLike) -> Callable[..., Any]:
    """The ``procedure(ground, **params)`` function of a procedure file; ProcedureError names
    the file when it is missing, does not import or defines no such function."""
    path = Path(path)
    if not path.is_file():
        raise ProcedureError(f"{path}: procedure file not found")
    name = "blacklion_procedure_" + "".join(c if c.isalnum() else "_" for c in path.stem)
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ProcedureError(f"{path}: not a Python file")
    module = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:  # noqa: BLE001 - reported with the file's name
        raise ProcedureError(f"{path}: cannot load: {exc!r}") from exc
    fn = getattr(module, "procedure", None)
    if not callable(fn):
        raise ProcedureError(f"{path}: defines no `def procedure(ground, **params)`")
    return fn
