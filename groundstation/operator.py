"""The operator's keyboard during a flight (``groundstation run``).

A :class:`KeyboardOperator` thread reads the ground station's stdin and queues
each command with ``loop.request`` on the flight loop, which takes one a frame
(:class:`groundstation.flight.FlightLoop`; :mod:`groundstation.mission`
decides what each command does in each phase):

    h  hold     level on the sonar (ALT_HOLD, throttle centred)
    l  land     the flow landing law
    a  abort    level and descend: the vehicle's own LAND mode
    d  disarm   motors off, now (on the deck; in the air it falls)
    q  quit     abort, and end the program once the vehicle is down (DONE)

On a terminal, stdin is put in cbreak mode so a single key acts at once (no
Enter); the terminal's settings are restored when the thread is stopped,
on an exception or Ctrl-C too (use it as a context manager), and at exit.
Ctrl-C still raises SIGINT (cbreak keeps ISIG): ``groundstation run``
handles it.  Anything else (a pipe, a file) is read as lines, ``hold`` or
``h`` and so on, so tests and scripts can drive a flight.  Unknown input is
ignored with a message: a stray key must never become a command.
"""
from __future__ import annotations

import atexit
import io
import os
import select
import sys
import threading

#: What the operator types -> the command.
ALIASES = {
    "h": "hold", "hold": "hold",
    "l": "land", "land": "land",
    "a": "abort", "abort": "abort",
    "d": "disarm", "disarm": "disarm",
    "q": "quit", "quit": "quit",
}
KEY_HELP = ("keys: h hold, l land, a abort (vehicle LAND mode), d disarm, "
            "q quit (abort, exit when down); Ctrl-C abort, twice to exit")
LINE_HELP = ("operator commands on stdin, one a line: hold, land, abort, disarm, quit "
             "(or h, l, a, d, q); Ctrl-C abort, twice to exit")


class KeyboardOperator:
    """Reads operator commands from ``stream`` (default stdin) and hands them to ``loop``.

    ``quit`` is set when the operator asked to end the program (the loop gets
    "abort"); ``history`` lists the commands given, in order.
    """

    def __init__(self, loop, stream=None, out=None, poll_s: float = 0.1):
        self.loop = loop
        self.stream = sys.stdin if stream is None else stream
        self.out = sys.stderr if out is None else out
        self.poll_s = poll_s
        self.quit = threading.Event()
        self.history: list[str] = []
        self._stop = threading.Event()
        self._fd = _fileno(self.stream)
        self.is_tty = self._fd is not None and os.isatty(self._fd)
        self._saved_tty = None
        self._thread = threading.Thread(target=self._run, name="keyboard-operator", daemon=True)

    # -- lifecycle ---------------------------------------------------------------------------
    def start(self) -> "KeyboardOperator":
        if self.is_tty:
            self._cbreak()
        self._say(KEY_HELP if self.is_tty else LINE_HELP)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop reading and give the terminal its settings back. Idempotent."""
        self._stop.set()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout=1.0)
        self._restore()

    def __enter__(self) -> "KeyboardOperator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def _cbreak(self) -> None:
        import termios
        import tty
        self._saved_tty = termios.tcgetattr(self._fd)
        atexit.register(self._restore)    # even if the program dies without unwinding
        tty.setcbreak(self._fd)

    def _restore(self) -> None:
        if self._saved_tty is not None:
            import termios
            saved, self._saved_tty = self._saved_tty, None
            try:
                termios.tcsetattr(self._fd, termios.TCSADRAIN, saved)
            except (termios.error, OSError):
                pass      # the terminal went away: nothing left to restore

    # -- input -------------------------------------------------------------------------------
    def handle(self, text: str) -> str | None:
        """One key or line -> the command given to the loop (None: ignored)."""
        word = text.strip().lower()
        if not word:
            return None
        command = ALIASES.get(word)
        if command is None:
            self._say(f"operator: {text.strip()!r} is not a command; "
                      + (KEY_HELP if self.is_tty else LINE_HELP))
            return None
        self.history.append(command)
        if command == "quit":
            self.quit.set()          # before the abort: the caller tells a quit's abort apart
            command = "abort"
        self.loop.request(command)
        self._say(f"operator: {self.history[-1]}")
        return command

    def _run(self) -> None:
        try:
            if self._fd is None:
                self._run_lines()
            else:
                self._run_fd()
        except Exception as exc:    # the flight goes on; the operator must know the keys are dead
            self._say(f"operator: keyboard input stopped: {exc}")

    def _run_fd(self) -> None:
        """select() with a timeout, so :meth:`stop` ends the thread without input."""
        pending = b""
        while not self._stop.is_set():
            ready, _, _ = select.select([self._fd], [], [], self.poll_s)
            if not ready:
                continue
            data = os.read(self._fd, 1024)
            if not data:
                break                # end of input: no more commands, the flight goes on
            if self.is_tty:
                for ch in data.decode("utf-8", "replace"):
                    self.handle(ch)
                continue
            pending += data
            while b"\n" in pending:
                line, pending = pending.split(b"\n", 1)
                self.handle(line.decode("utf-8", "replace"))
        if pending and not self._stop.is_set():
            self.handle(pending.decode("utf-8", "replace"))

    def _run_lines(self) -> None:
        """A stream with no file descriptor (e.g. io.StringIO): plain readline."""
        for line in iter(self.stream.readline, ""):
            if self._stop.is_set():
                break
            self.handle(line)

    def _say(self, text: str) -> None:
        print(text, file=self.out, flush=True)


def _fileno(stream) -> int | None:
    try:
        return stream.fileno()
    except (AttributeError, io.UnsupportedOperation, ValueError):
        return None
