"""Ctrl-C and SIGTERM for the command line: one line, the exit status, nothing half-written.

Inside :func:`handled` (what :func:`jaxlight.cli.main` runs under, in the main thread):

* Run as the command (``hard_exit``), a signal ends the process at once: the handler prints
  ``jaxlight: interrupted`` (SIGINT, status 130) or ``jaxlight: terminated`` (SIGTERM, 143)
  and calls ``os._exit``. Nothing is being written then, so nothing is half-written, and no
  exception is raised into code that may not survive it (a C extension's import, XLA's
  compiler, a garbage-collection callback).
* Two places raise instead: an atomic write in progress (:func:`jaxlight.files.writing`),
  which unwinds and removes its temporary files before the dispatcher prints the line; and,
  for Ctrl-C, code that catches it to finish cleanly (:func:`jaxlight.interrupts.catching`:
  ``fit``'s solver loop, after which ``jaxlight fit`` writes the best fit so far, marked as
  interrupted, and returns 130). SIGINT raises ``KeyboardInterrupt``, SIGTERM
  :class:`Terminated` (a ``BaseException``, so no ``except Exception`` swallows it).
  In-process (``main(argv)``, the tests) every signal raises.
* An exception raised where Python only reports it ("Exception ignored in ...", or C code
  that prints it with ``PyErr_Print``) would be lost: ``sys.unraisablehook`` and
  ``sys.excepthook`` catch it and have the watchdog deliver the signal to the main thread
  again (``_thread.interrupt_main``) once that code has returned.
* Python runs a signal handler only between bytecodes, so a main thread inside a long C++
  call (XLA compiling a program) would not react until the call returns. A watchdog thread,
  woken by ``signal.set_wakeup_fd`` as the signal arrives, waits :data:`GRACE` seconds for the
  handler to run; if it has not, and no atomic write is in progress, it prints the same line
  and ends the process with ``os._exit`` and the same status (as the command only).
"""

from __future__ import annotations

import _thread
import contextlib
import os
import signal
import sys
import threading
import time

from .. import files, interrupts

__all__ = ["GRACE", "INTERRUPTED", "TERMINATED", "Received", "Terminated", "handled"]

GRACE = 1.5  # seconds the main thread has to react before the watchdog ends the process
INTERRUPTED = 130  # 128 + SIGINT
TERMINATED = 143  # 128 + SIGTERM
_AGAIN = 0x80  # on the watchdog's pipe: deliver the signal (the low bits) to the main thread again


class Terminated(BaseException):
    """SIGTERM arrived (raised in the main thread by :func:`handled`'s handler)."""


def _exit(prog: str, signum: int) -> None:
    what, status = ("interrupted", INTERRUPTED) if signum == signal.SIGINT else ("terminated", TERMINATED)
    os.write(2, f"{prog}: {what}\n".encode())
    os._exit(status)


def _watch(read_fd: int, reacted: dict[int, threading.Event], stop: threading.Event, prog: str, state,
           hard_exit: bool) -> None:
    while True:
        try:
            data = os.read(read_fd, 64)
        except OSError:
            return
        if not data or stop.is_set():
            return
        for signum in set(data):
            if signum & _AGAIN:  # after the hook that reported it has returned
                time.sleep(0.01)
                if not (stop.is_set() or state.settled):
                    _thread.interrupt_main(signum & ~_AGAIN)
                continue
            event = reacted.get(signum)
            if event is None:
                continue
            if not event.wait(GRACE):
                while files.writing() and not event.is_set():  # a write ends soon; then the handler runs
                    time.sleep(0.05)
            if event.is_set():
                event.clear()
                continue
            if stop.is_set():
                return
            if hard_exit:
                _exit(prog, signum)


class Received:
    """What :func:`handled` yields: ``received``, the signals whose handler has run, in order
    (an error that follows one is the signal's doing, whatever its type)."""

    def __init__(self):
        self.received: list[int] = []
        self.settled = False  # the command has taken its exit path: lost signals are not delivered again
        self.reported = False  # its one line is printed


@contextlib.contextmanager
def handled(prog: str = "jaxlight", hard_exit: bool = False):
    """Install the handlers (and, with ``hard_exit``, the watchdog) for the block, only in
    the main thread (a no-op elsewhere), and restore the previous ones after it. Yields a
    :class:`Received`."""
    state = Received()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return
    reacted = {signal.SIGINT: threading.Event(), signal.SIGTERM: threading.Event()}

    def on_int(signum, frame):
        state.received.append(signal.SIGINT)
        reacted[signal.SIGINT].set()
        if hard_exit and not files.writing() and not interrupts.caught():
            _exit(prog, signal.SIGINT)
        raise KeyboardInterrupt

    def on_term(signum, frame):
        state.received.append(signal.SIGTERM)
        reacted[signal.SIGTERM].set()
        if hard_exit and not files.writing():
            _exit(prog, signal.SIGTERM)
        raise Terminated

    previous = {s: signal.getsignal(s) for s in reacted}
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)
    stop = threading.Event()
    try:
        previous_fd = signal.set_wakeup_fd(write_fd, warn_on_full_buffer=False)
    except ValueError:  # not the main thread of the main interpreter
        os.close(read_fd)
        os.close(write_fd)
        yield state
        return
    if previous[signal.SIGINT] is not signal.SIG_IGN:  # keep Ctrl-C ignored under nohup
        signal.signal(signal.SIGINT, on_int)
    if previous[signal.SIGTERM] is not signal.SIG_IGN:
        signal.signal(signal.SIGTERM, on_term)
    previous_hook = sys.unraisablehook

    def unraisable(info):  # the handler's exception was lost: the watchdog delivers the signal again
        lost = {KeyboardInterrupt: signal.SIGINT, Terminated: signal.SIGTERM}.get(type(info.exc_value))
        if lost is None:
            previous_hook(info)
        else:
            try:
                os.write(write_fd, bytes([_AGAIN | lost]))
            except OSError:
                pass

    previous_excepthook = sys.excepthook

    def printed(kind, value, tb):  # C code that prints and clears an error (PyErr_Print): the same
        lost = {KeyboardInterrupt: signal.SIGINT, Terminated: signal.SIGTERM}.get(kind)
        if lost is None:
            previous_excepthook(kind, value, tb)
        else:
            try:
                os.write(write_fd, bytes([_AGAIN | lost]))
            except OSError:
                pass

    sys.unraisablehook = unraisable
    sys.excepthook = printed
    watchdog = threading.Thread(target=_watch, args=(read_fd, reacted, stop, prog, state, hard_exit), daemon=True,
                                name="jaxlight-signal-watchdog")
    watchdog.start()
    try:
        yield state
    finally:
        stop.set()
        for s in previous:  # the exit status is decided: a signal from here on is dropped
            signal.signal(s, lambda signum, frame: None)
        signal.set_wakeup_fd(previous_fd)
        os.close(write_fd)  # the watchdog's read returns b""
        watchdog.join(timeout=1.0)
        os.close(read_fd)
        sys.unraisablehook = previous_hook
        sys.excepthook = previous_excepthook
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)
        sys.stderr.flush()
