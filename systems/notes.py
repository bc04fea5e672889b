"""The project's notes: one ``note: ...`` line on stderr per distinct message and process.

What a user should know about a run but that does not stop it (a default adapted to the arm, a
file's tag the simulator ignores, a solver's numerical report) is printed as one line
``note: <text>`` on stderr, once per process however often the cause repeats (a robot file is
parsed for every plant of a run; a design solves many programs). :func:`note` prints one.

Drake logs through Python's ``logging`` (the ``drake`` logger; ``pydrake.common.configure_logging``
documents it). Its lines reach the project's output only as notes:

- :func:`parser_notes`: around one parse of a robot file, the parser's warnings (``A joint has
  specified a non-zero value for the 'friction' attribute ...``, ``... mechanicalReduction ...``) are
  collected and printed as one note per kind, naming the file and how often it occurs
  (``systems.robot`` parses every file through it); ``systems.lmi_solve.solver_notes`` does the same
  around one LMI design (Clarabel's ``NumericalError`` at INFO, once per message and process).
- :func:`route_drake_log_to_notes`: every other record of the ``drake`` logger (e.g. a solver's
  ``Clarabel returns NumericalError`` at INFO) becomes a note, once per text, instead of a raw
  ``INFO:drake:...`` line; the scripts install it (``diagrams.cli.run``). Records below
  ``logging.INFO`` are dropped, as Drake's default level does.
"""
from __future__ import annotations

import contextlib
import logging
import re
import sys
import threading

__all__ = ["note", "note_once", "collected_drake_log", "silence_notes", "parser_notes", "route_drake_log_to_notes", "DrakeNotesHandler", "condensed"]

_PRINTED: set[str] = set()          # the notes this process has printed (their text)
_KEYS: set[str] = set()             # the keys of note_once this process has noted
_SILENT = threading.Event()         # set in a worker process whose notes are its parent's
_LOCK = threading.Lock()
# "<literal-string>.urdf:54: warning: A joint has ..." (Drake's parser diagnostics: file, line, level)
_LOCATION = re.compile(r"^(?P<file>\S+?):(?P<line>\d+): (?:warning|error): (?P<text>.*)$", re.DOTALL)


def note(text: str) -> bool:
    """Print ``note: <text>`` on stderr unless this process printed the same text already; returns
    whether it printed."""
    with _LOCK:
        if text in _PRINTED or _SILENT.is_set():
            return False
        _PRINTED.add(text)
    print(f"note: {text}", file=sys.stderr, flush=True)
    return True


def silence_notes() -> None:
    """No note from this process any more, and no raw Drake line either: for a worker process that
    repeats part of its parent's run (its notes would be the parent's, printed twice)."""
    _SILENT.set()
    route_drake_log_to_notes()


def condensed(message: str) -> tuple[str, int | None]:
    """A Drake log message without its parser location: (text, line) (line None when it has none)."""
    match = _LOCATION.match(message.strip())
    if match is None:
        return message.strip(), None
    return match.group("text").strip(), int(match.group("line"))


class DrakeNotesHandler(logging.Handler):
    """A ``logging`` handler that prints each distinct Drake record as one note (``note: drake: ...``)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text, _ = condensed(record.getMessage())
            note(f"drake: {text}")
        except Exception:   # noqa: BLE001 - logging's own convention: a handler never raises
            self.handleError(record)


class _Collector(logging.Handler):
    """Counts the records of one parse by text (their parser locations removed: the lines are those
    of the edited text the parser sees, not of the file)."""

    def __init__(self) -> None:
        super().__init__(level=logging.INFO)
        self.found: dict[str, int] = {}

    def emit(self, record: logging.LogRecord) -> None:
        text, _ = condensed(record.getMessage())
        self.found[text] = self.found.get(text, 0) + 1


@contextlib.contextmanager
def collected_drake_log():
    """While the block runs, the ``drake`` logger's records go to one :class:`_Collector` only (yielded):
    not to the notes handler, not to the root logger. The root logger holds a ``NullHandler`` meanwhile:
    drake's C++ sink calls ``logging.basicConfig()`` on a root without handlers, which would print every
    later record raw (``INFO:drake:...``) for the rest of the process."""
    logger, root = logging.getLogger("drake"), logging.getLogger()
    collector, placeholder = _Collector(), logging.NullHandler()
    handlers, propagate = logger.handlers[:], logger.propagate
    logger.handlers, logger.propagate = [collector], False
    root.addHandler(placeholder)
    try:
        yield collector
    finally:
        root.removeHandler(placeholder)
        logger.handlers, logger.propagate = handlers, propagate


def note_once(key: str, text: str) -> bool:
    """Print ``note: <text>`` unless this process printed a note for ``key`` already (a message whose
    count changes from one occurrence to the next: ``key`` is the message, ``text`` says how often)."""
    with _LOCK:
        if key in _KEYS:
            return False
        _KEYS.add(key)
    return note(text)


@contextlib.contextmanager
def parser_notes(source: str):
    """Collect the ``drake`` logger's records while a robot file is parsed and print them as notes,
    one per kind: ``note: drake: z1.urdf (6 times): A joint has specified ...``; ``source``:
    the file's name (the parser sees the edited text as ``<literal-string>.urdf``)."""
    with collected_drake_log() as collector:
        yield collector
    for text, count in collector.found.items():
        note(f"drake: {source}{f' ({count} times)' if count > 1 else ''}: {text}")


def route_drake_log_to_notes() -> None:
    """Every record of the ``drake`` logger from now on is a note (:class:`DrakeNotesHandler`),
    not a raw log line (it no longer reaches the root logger's handlers). Idempotent."""
    logger = logging.getLogger("drake")
    if not any(isinstance(handler, DrakeNotesHandler) for handler in logger.handlers):
        logger.addHandler(DrakeNotesHandler(level=logging.INFO))
    logger.propagate = False
