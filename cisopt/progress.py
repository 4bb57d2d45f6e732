"""Progress and informational output of the command line on stderr (one home).

Every verb with progress uses :class:`Progress`, a ``progress(done, total)``
callback, the shape the library functions take (``compare(config,
progress=...)``, ``map_cells``, ``train_seeds``, ``run_scan``):

* on a terminal, a tqdm bar with the elapsed time, the rate and the ETA;
* otherwise (CI logs, pipes, ``tee``), one plain line when the step starts
  reporting, one every :data:`PLAIN_INTERVAL` seconds and one at its end,
  e.g. ``episodes: 12/40 (30 %), 0:18 elapsed, ETA 0:42``.

:func:`heartbeat` covers a step without a ``progress`` callback (the
figures of ``compare``, the calibration of ``train-region``): it reports the
elapsed time, without an ETA, on the same schedule.

:func:`configure` sets the verbosity of ``cisopt -q``/``-v``: quiet hides the
progress and the informational lines (logger ``cisopt.cli`` at INFO), not the
warnings and errors; verbose shows the library's debug records (logger
``cisopt``). The environment variable ``CISOPT_PROGRESS_INTERVAL`` (seconds)
overrides :data:`PLAIN_INTERVAL`.
"""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TextIO

__all__ = ["PLAIN_INTERVAL", "Progress", "Heartbeat", "heartbeat", "configure", "enabled",
           "info", "logger"]

#: Seconds between two plain progress lines when stderr is not a terminal.
PLAIN_INTERVAL = 10.0

#: The command line's own records (informational lines at INFO).
logger = logging.getLogger("cisopt.cli")

_state = {"progress": True}
_lock = threading.Lock()
_active = [0]  # progress bars drawing now (a heartbeat stays quiet meanwhile)


def _interval() -> float:
    raw = os.environ.get("CISOPT_PROGRESS_INTERVAL")
    try:
        value = float(raw) if raw else PLAIN_INTERVAL
    except ValueError:
        value = PLAIN_INTERVAL
    return value if value > 0 else PLAIN_INTERVAL


class _StderrHandler(logging.Handler):
    """Writes each record to the *current* ``sys.stderr`` (pytest's capture swaps it)."""

    def emit(self, record: logging.LogRecord) -> None:
        try:
            msg = self.format(record)
            with _lock:
                sys.stderr.write(msg + "\n")
                sys.stderr.flush()
        except Exception:  # pragma: no cover - logging must never raise
            self.handleError(record)


class _Format(logging.Formatter):
    """INFO records as their bare text (the lines the CLI always printed), others named."""

    def format(self, record: logging.LogRecord) -> str:
        text = record.getMessage()
        if record.levelno == logging.INFO and record.name.startswith("cisopt.cli"):
            return text
        return f"{record.levelname.lower()}: {record.name}: {text}"


def configure(verbosity: int = 0) -> None:
    """Set the output of one command: ``-1`` quiet, ``0`` normal, ``1`` verbose.

    Installs one handler on the ``cisopt`` logger (idempotent): quiet shows
    warnings and errors only and no progress; normal shows the CLI's
    informational lines and the progress; verbose adds the library's debug
    records.
    """
    root = logging.getLogger("cisopt")
    if not any(isinstance(h, _StderrHandler) for h in root.handlers):
        handler = _StderrHandler()
        handler.setFormatter(_Format())
        root.addHandler(handler)
    root.setLevel(logging.WARNING if verbosity < 0 else
                  logging.DEBUG if verbosity > 0 else logging.INFO)
    _state["progress"] = verbosity >= 0


def enabled() -> bool:
    """Whether progress is shown (not ``-q``)."""
    return _state["progress"]


def info(message: str, *args: Any) -> None:
    """An informational line on stderr (hidden by ``-q``)."""
    logger.info(message, *args)


def _clock(seconds: float) -> str:
    """``0:07``, ``12:34`` or ``1:02:03``."""
    s = int(max(seconds, 0.0) + 0.5)
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


def _tqdm() -> Any:
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm is a dependency; plain lines without it
        return None
    return tqdm


class Progress:
    """A ``progress(done, total)`` callback that draws one step's progress on stderr.

    Args:
        label: The step's name, first on every line (``episodes``, ``DNN2``).
        stream: Where to write (default: ``sys.stderr`` at the first call).
        tty: Force the terminal (True) or the plain-line (False) form.
        interval: Seconds between plain lines (default :data:`PLAIN_INTERVAL`).
        on_done: Called once when ``done >= total``.
    """

    def __init__(self, label: str, *, stream: TextIO | None = None, tty: bool | None = None,
                 interval: float | None = None,
                 on_done: Callable[[], None] | None = None) -> None:
        self.label = label
        self.t0 = time.perf_counter()
        self._stream = stream
        self._tty = tty
        self.interval = _interval() if interval is None else interval
        self._bar: Any = None
        self._last = -float("inf")
        self._started = False
        self._finished = False
        self._on_done = on_done

    @property
    def stream(self) -> TextIO:
        """The stream written to."""
        return sys.stderr if self._stream is None else self._stream

    @property
    def tty(self) -> bool:
        """Whether the terminal form is drawn."""
        if self._tty is None:
            isatty = getattr(self.stream, "isatty", None)
            self._tty = bool(isatty and isatty()) and _tqdm() is not None
        return self._tty

    def __call__(self, done: int, total: int) -> None:
        """Report ``done`` of ``total`` (the step ends at ``done >= total``)."""
        done, total = int(done), max(int(total), 1)
        if self._finished:
            return
        if not self._started:
            self._started = True
            with _lock:
                _active[0] += 1
        finished = done >= total
        if enabled():
            if self.tty:
                self._draw_bar(done, total)
            else:
                self._draw_line(done, total, finished)
        if finished:
            self.close()

    def _draw_bar(self, done: int, total: int) -> None:
        if self._bar is None:
            self.stream.write("\r\x1b[2K")  # over a heartbeat's line
            self._bar = _tqdm()(total=total, desc=self.label, file=self.stream, leave=True,
                                dynamic_ncols=True, mininterval=0.2, unit="")
            self._bar.start_t = self._bar.last_print_t = self.t0  # elapsed since the step began
        if self._bar.total != total:
            self._bar.total = total
        self._bar.update(done - self._bar.n)

    def _draw_line(self, done: int, total: int, finished: bool) -> None:
        now = time.perf_counter()
        if not (finished or now - self._last >= self.interval):
            return
        self._last = now
        elapsed = now - self.t0
        line = f"{self.label}: {done}/{total} ({100 * done / total:.0f} %), {_clock(elapsed)}"
        if finished:
            line += " in all"
        else:
            line += " elapsed"
            if done > 0:
                line += f", ETA {_clock(elapsed / done * (total - done))}"
        with _lock:
            self.stream.write(line + "\n")
            self.stream.flush()

    def close(self) -> None:
        """End the step (idempotent): close the bar, call ``on_done``."""
        if self._finished:
            return
        self._finished = True
        if self._bar is not None:
            self._bar.close()
        if self._started:
            with _lock:
                _active[0] -= 1
        if self._on_done is not None:
            self._on_done()


class Heartbeat:
    """Elapsed-time lines for a step that reports no progress (no ETA: its length is unknown).

    A background thread writes ``LABEL: PHASE, 0:20 elapsed`` every
    ``interval`` seconds when stderr is not a terminal (every second, on
    one redrawn line, on a terminal) while no :class:`Progress` bar draws.
    Set :attr:`phase` to say what runs now.
    """

    def __init__(self, label: str, phase: str = "", *, stream: TextIO | None = None,
                 tty: bool | None = None, interval: float | None = None) -> None:
        self.label = label
        self.phase = phase
        self.t0 = time.perf_counter()
        self._stream = stream
        self.tty = (bool(getattr(self.stream, "isatty", lambda: False)())
                    if tty is None else tty)
        self.interval = (1.0 if self.tty else _interval()) if interval is None else interval
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._drawn = False

    @property
    def stream(self) -> TextIO:
        """The stream written to."""
        return sys.stderr if self._stream is None else self._stream

    def _text(self) -> str:
        phase = f": {self.phase}" if self.phase else ""
        return f"{self.label}{phase}, {_clock(time.perf_counter() - self.t0)} elapsed"

    def _run(self) -> None:
        while not self._stop.wait(self.interval):
            if not enabled() or _active[0]:
                continue
            with _lock:
                if self.tty:
                    self.stream.write("\r\x1b[2K" + self._text())
                    self._drawn = True
                else:
                    self.stream.write(self._text() + "\n")
                self.stream.flush()

    def start(self) -> Heartbeat:
        """Start the thread."""
        self._thread = threading.Thread(target=self._run, name="cisopt-heartbeat", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the thread (and end a redrawn terminal line)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        if self._drawn:
            with _lock:
                self.stream.write("\n")
                self.stream.flush()
            self._drawn = False


@contextlib.contextmanager
def heartbeat(label: str, phase: str = "", **kw: Any) -> Iterator[Heartbeat]:
    """Elapsed-time lines while the ``with`` block runs (a started :class:`Heartbeat`)."""
    hb = Heartbeat(label, phase, **kw).start()
    try:
        yield hb
    finally:
        hb.stop()
