"""Exceptions raised by huauv. Each message is the Rust library's, naming the file, line and field.

Every class derives from :class:`huauv.Error`, and also from the builtin a Python user would
catch for it (``ValueError`` for bad input, ``FileNotFoundError`` for a missing file).
"""

from __future__ import annotations


class Error(Exception):
    """Base class of every huauv error."""


class ArgumentError(Error, ValueError):
    """A wrong argument from Python: an array of the wrong shape, a pose outside the tank."""


class PlacementError(ArgumentError):
    """A Ray run that asks for more than its cluster has (CPUs on one node, GPUs on the
    driver's); the message names what was asked, what the cluster has and the flags that fit."""


class ParseError(Error, ValueError):
    """A file (scene, vehicle, training config, checkpoint, CSV) that does not parse."""


class InvalidError(Error, ValueError):
    """A value out of its allowed range; the message names the field."""


class UnknownNameError(Error, ValueError):
    """A name that does not exist: scene, domain, policy, sensor, backend, setting."""


class ActionError(Error, ValueError):
    """An action that cannot be simulated (NaN or infinite); nothing was simulated."""


class StateError(Error, RuntimeError):
    """A call in a state that does not allow it (step before reset, an interrupted run)."""


class GpuError(Error, RuntimeError):
    """The GPU back end failed (no adapter, a lost device); the message names the step."""


class IoError(Error, OSError):
    """A file or folder that could not be read or written."""


class FileNotFoundError(Error, FileNotFoundError):  # noqa: A001 - also the builtin, on purpose
    """A file or folder that does not exist (a scene, a policy folder, a checkpoint)."""


class InternalError(Error, RuntimeError):
    """A bug in huauv (a Rust panic), caught before it could abort Python."""


__all__ = [
    "Error",
    "ArgumentError",
    "PlacementError",
    "ParseError",
    "InvalidError",
    "UnknownNameError",
    "ActionError",
    "StateError",
    "GpuError",
    "IoError",
    "FileNotFoundError",
    "InternalError",
]
