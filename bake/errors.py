"""User-facing errors.

Every problem with a user's input (a file, a scene key, a value) is raised as
:class:`InputError`. The command line turns it into one line
``vbake: error: <message>`` and exit status 2; anything else is an internal
error (exit status 1).
"""
from __future__ import annotations

from contextlib import contextmanager
from pathlib import Path


class InputError(ValueError):
    """Bad input: names the file and, where there is one, the key.

    Parameters
    ----------
    message : str
        What is wrong, in plain words.
    file : str or Path, optional
        The file the problem is in.
    key : str, optional
        The dotted key inside the file (``lights[2].cutoff``), or a line
        (``line 14``).

    Examples
    --------
    >>> str(InputError("must be >= 0", file="scene.toml", key="materials.red.shininess"))
    'scene.toml: materials.red.shininess: must be >= 0'
    """

    def __init__(self, message: str, *, file: str | Path | None = None, key: str | None = None):
        self.message = message
        self.file = None if file is None else str(file)
        self.key = key
        parts = [p for p in (self.file, key, message) if p]
        super().__init__(": ".join(parts))


_HELD: list[list] = []  # messages (str) and deferred InputErrors


def warn(message: str) -> None:
    """Send a warning to the ``vbake`` logger (stderr on the command line), or, inside
    :func:`hold_warnings`, keep it for the caller."""
    if _HELD:
        _HELD[-1].append(message)
        return
    import logging

    logging.getLogger("vbake").warning(message)


def defer(error: InputError) -> None:
    """Raise ``error``, or, inside :func:`hold_warnings`, keep it with the held messages.

    A reader defers what is wrong with a file's material (a texture that is missing): the
    bake raises it only if it lights faces with that material, so a scene that replaces
    the material, or ``vbake normals``, which needs none, is not refused.
    """
    if _HELD:
        _HELD[-1].append(error)
        return
    raise error


@contextmanager
def hold_warnings():
    """Keep the :func:`warn` messages of a block instead of printing them.

    The readers hold back what they say about a file's material, so that a bake warns
    only about the materials the scene does not replace.

    Examples
    --------
    >>> with hold_warnings() as held:
    ...     warn("about a material")
    >>> held
    ['about a material']
    """
    held: list[str] = []
    _HELD.append(held)
    try:
        yield held
    finally:
        _HELD.pop()
