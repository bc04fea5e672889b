"""One simulation in a second (spawned) process: :class:`ParallelWorker`.

The machinery shared by the runs that put an independent part of a diagram on a spare core: the
certified run's Cartesian side (:class:`diagrams.run.replay.ParallelRecording`) and the contact
mode's oracle twin (:class:`diagrams.run.contact_twin.ParallelTwin`). The worker calls a
module-level function and sends its value back through a pipe; optionally it also gets an inbox
(a second pipe) through which this process streams it what it needs while both run.

Every way the worker can fail to deliver (could not start, raised, its value does not pickle, its
process died, it stayed silent too long after :meth:`ParallelWorker.result` was called) ends in the
same place: :meth:`~ParallelWorker.result` returns ``None`` and prints one ``note:`` line saying
why and what the run does instead (the caller's fallback), and :meth:`~ParallelWorker.summary`
says it again for metrics.json.
"""
from __future__ import annotations

import sys
import time

from systems.notes import silence_notes

RESULT_TIMEOUT_S = 600.0   # [s] the longest wait in ParallelWorker.result for a worker alive but silent
WORKER_POLL_S = 0.1        # [s] how often ParallelWorker.result checks that its worker is alive


def _work_into(connection, work, arguments: tuple, inbox=None) -> None:
    """The worker process: sends ``("ok", work(*arguments[, inbox]))``, or ``("error", exception)``
    when it raised or its value does not pickle. It prints no note (the same files and models as the
    main process: its notes would be printed twice, ``systems.notes``)."""
    silence_notes()
    try:
        message = ("ok", work(*arguments) if inbox is None else work(*arguments, inbox))
    except Exception as error:   # noqa: BLE001 - any failure goes back to the caller, who falls back and says why
        message = ("error", error)
    try:
        connection.send(message)
    except Exception as error:   # noqa: BLE001 - pickling failed before anything was written
        connection.send(("error", RuntimeError(f"its result does not pickle: {type(error).__name__}: {error}")))
    finally:
        connection.close()
        if inbox is not None:
            inbox.close()


class ParallelWorker:
    """``work(*arguments)`` (a module-level function) in a spawned process, started now and
    collected by :meth:`result`; with ``inbox`` the worker is called ``work(*arguments, inbox)`` with
    the receiving end of a pipe that :meth:`send` writes to.

    ``name`` names the worker in the notes (``"parallel recording worker"``), ``product`` what it
    delivers (``"recording"``), ``fallback`` what the run does when it does not (``"the run simulates
    its Cartesian side live"``); ``timeout_s`` [s]: the longest :meth:`result` waits for a worker
    alive but silent. The worker prints no progress (its lines would interleave with this process's).
    """

    def __init__(self, work, arguments: tuple, name: str, product: str, fallback: str,
                 timeout_s: float = RESULT_TIMEOUT_S, inbox: bool = False):
        import multiprocessing

        self.failure: str | None = None          # why the value was not delivered (None: not failed)
        self.timeout_s = float(timeout_s)
        self.name, self.product, self.fallback = name, product, fallback
        self._delivered = False
        self._process = self._connection = self._inbox = None
        try:
            spawn = multiprocessing.get_context("spawn")
            self._connection, sending = spawn.Pipe(duplex=False)
            receiving = None
            if inbox:
                receiving, self._inbox = spawn.Pipe(duplex=False)
            self._process = spawn.Process(target=_work_into, daemon=True, args=(sending, work, arguments, receiving))
            self._process.start()
            sending.close()                      # this process keeps the receiving end only: EOF when the worker ends
            if receiving is not None:
                receiving.close()
        except (OSError, RuntimeError, AssertionError) as error:   # AssertionError: a daemonic caller
            self.close()
            self._fail("could not start", error)

    def _fail(self, what: str, error: BaseException | None = None) -> None:
        cause = "" if error is None else f": {type(error).__name__}: {error}"
        self.failure = f"the {self.name} {what}{cause}"

    def send(self, message) -> bool:
        """Send ``message`` to the worker's inbox; False when it cannot take it (not started, or it
        stopped reading: it ended, with a value or not, which :meth:`result` tells). Blocks while the
        pipe is full (the worker reads it between its steps)."""
        if self._inbox is None:
            return False
        try:
            self._inbox.send(message)
            return True
        except (OSError, EOFError):              # BrokenPipeError: the worker closed its end
            self._inbox.close()
            self._inbox = None
            return False

    def result(self):
        """The worker's value, or None (with a ``note:`` line on stderr and :attr:`failure` set)."""
        try:
            if self._process is None:
                if self.failure is None:
                    self.failure = f"the {self.name} was not started"
                return self._note()
            message = self._receive()
            if message is None:
                return self._note()
            status, value = message
            if status != "ok":
                self._fail("failed", value)
                return self._note()
            self._delivered = True
            return value
        finally:
            self.close()

    def _receive(self):
        """The worker's message, or None (:attr:`failure` set) when it died or stayed silent too long."""
        deadline = time.monotonic() + self.timeout_s
        while not self._connection.poll(WORKER_POLL_S):
            if not self._process.is_alive() and not self._connection.poll(0):
                self._fail(f"died without delivering its {self.product} (exit code {self._process.exitcode})")
                return None
            if time.monotonic() > deadline:
                self._fail(f"delivered nothing within {self.timeout_s:g} s (timeout_s)")
                return None
        try:
            return self._connection.recv()
        except (EOFError, OSError):             # the worker ended mid-message or without one
            self._process.join(WORKER_POLL_S)
            self._fail(f"died without delivering its {self.product} (exit code {self._process.exitcode})")
            return None

    def _note(self) -> None:
        print(f"note: {self.failure}; {self.fallback}", file=sys.stderr, flush=True)
        return None

    @property
    def delivered(self) -> bool:
        """Whether :meth:`result` returned the worker's value."""
        return self._delivered

    def close(self) -> None:
        """Stop the worker (at once, whether or not it finished)."""
        if self._inbox is not None:
            self._inbox.close()
            self._inbox = None
        if self._process is not None:
            if self._process.is_alive():
                self._process.terminate()
            self._process.join()
            self._process = None
        if self._connection is not None:
            self._connection.close()
            self._connection = None


__all__ = ["ParallelWorker", "RESULT_TIMEOUT_S", "WORKER_POLL_S"]
