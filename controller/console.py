"""What a command shows the operator, and the log behind it.

Every line a ``cellctl`` command shows on stderr goes through one
:class:`Console`: log records (through :class:`ConsoleHandler`), the
wizard's messages and progress bars (:class:`controller.wizard_ui.Prompter`)
and ``cellctl run``'s line for the cycle in progress.  On a terminal the
console keeps one *live* line at the bottom (a bar, the cycle in progress),
redrawn in place; before any permanent line is written the live line is
erased, and it is drawn again below, so a log line never runs into a bar.
Off a terminal (a pipe, a file, CI) there is no live line at all.

Logging (:func:`setup_logging`, called once by the CLI):

* the console shows WARNING and above (``--log-level`` changes that), without
  timestamps, each distinct warning once (numbers aside: ``residual 1.137 mm`` and
  ``residual 1.136 mm`` are one warning; once per 10 minutes in a long run), every
  error;
* :func:`start_file_log` adds the full log, rotated, with timestamps: DEBUG
  of cellctl's own packages, INFO and above of the libraries;
* library records (pymodbus, transitions, ...) go to the log file only: cellctl's
  own warning or error says the same in the operator's words;
* Python warnings (numpy's ``RuntimeWarning``, ...) go to the log file only,
  never raw to the terminal (:func:`logging.captureWarnings`); OpenCV's own
  messages are silenced around image reads (:func:`quiet_native_stderr`).

:func:`teardown_logging` undoes all of it (the CLI's ``main`` runs in tests too).
"""

from __future__ import annotations

import contextlib
import logging
import logging.handlers
import os
import re
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

log = logging.getLogger(__name__)

#: packages whose DEBUG records the log file keeps (libraries: INFO and above)
OWN_PACKAGES = ("cellctl", "controller", "vision", "calib", "mocks", "benchmarks")
#: libraries that log at INFO on every state change or request: WARNING in the file
CHATTY_LIBRARIES = ("transitions", "pymodbus", "matplotlib", "PIL", "asyncio", "asyncua")
FILE_FORMAT = "%(asctime)s %(levelname)s %(name)s [%(threadName)s]: %(message)s"
LOG_MAX_BYTES_DEFAULT = 5 * 1024 * 1024
LOG_BACKUPS_DEFAULT = 5

_HANDLER_TAG = "_cellctl_handler"
_saved_levels: dict[str, int] = {}        # logger name -> level before setup_logging


def _isatty(stream) -> bool:
    try:
        return bool(stream.isatty())
    except (AttributeError, ValueError, OSError):
        return False


class Console:
    """Permanent lines above one live line, on one stream (default: ``sys.stderr``).

    Parameters
    ----------
    stream : text stream, optional
        Default: ``sys.stderr`` as it is at each write (tests swap it).
    tty : bool, optional
        Draw the live line; default ``stream.isatty()``.

    Thread-safe: the cell's threads log while the main thread draws.
    """

    def __init__(self, stream=None, tty: bool | None = None):
        self._stream = stream
        self._tty = tty
        self._live = ""
        self._lock = threading.RLock()

    @property
    def stream(self):
        return self._stream if self._stream is not None else sys.stderr

    @property
    def tty(self) -> bool:
        return _isatty(self.stream) if self._tty is None else bool(self._tty)

    def _fit(self, text: str) -> str:
        # a live line that wraps cannot be redrawn with a carriage return
        width = shutil.get_terminal_size((100, 24)).columns
        return text if len(text) < width else text[:max(10, width - 2)] + "~"

    def _erase(self, out) -> None:
        if self._live and self.tty:
            out.write("\r\033[K")

    def _draw(self, out) -> None:
        if self._live and self.tty:
            out.write(self._fit(self._live))

    def line(self, text: str, stream=None) -> None:
        """Write ``text`` as a permanent line (on ``stream``, default the console's own:
        ``cellctl run`` writes its cycle lines to stdout, the live line stays on stderr)."""
        with self._lock:
            out = self.stream
            self._erase(out)
            out.flush()
            target = stream if stream is not None else out
            target.write(text + "\n")
            target.flush()
            self._draw(out)
            out.flush()

    def prompt(self, text: str) -> None:
        """Write a question without a newline (the answer is typed after it)."""
        with self._lock:
            out = self.stream
            self._erase(out)
            self._live = ""
            out.write(text)
            out.flush()

    def live(self, text: str) -> None:
        """Show ``text`` as the live line (a terminal only; nothing elsewhere)."""
        if not self.tty:
            return
        with self._lock:
            out = self.stream
            self._live = text
            out.write("\r" + self._fit(text) + "\033[K")
            out.flush()

    def end_live(self, keep: bool = False) -> None:
        """Remove the live line, or with ``keep`` leave it as a permanent line."""
        with self._lock:
            if not self._live:
                return
            out = self.stream
            if self.tty:
                out.write("\r" + self._fit(self._live) + "\033[K\n" if keep else "\r\033[K")
                out.flush()
            self._live = ""

    @property
    def live_text(self) -> str:
        return self._live


_CONSOLE = Console()


def console() -> Console:
    """The process's console on ``sys.stderr``."""
    return _CONSOLE


def console_for(stream=None, tty: bool | None = None) -> Console:
    """The shared console when ``stream`` is stderr (or None), else a private one."""
    if (stream is None or stream is sys.stderr or stream is sys.__stderr__) and tty is None:
        return _CONSOLE
    return Console(stream, tty)


# -- logging -----------------------------------------------------------------------------------
_NUMBER = re.compile(r"[-+]?\d+(?:\.\d+)?")


class OncePerCommand(logging.Filter):
    """Let each distinct warning through once; numbers do not make a warning distinct.

    "Once" is once per ``window_s`` (10 minutes): a cell runs for weeks, and the same
    warning an hour later is news again.  Errors are always shown.
    """

    def __init__(self, window_s: float = 600.0, clock=time.monotonic):
        super().__init__()
        self.window_s, self.clock = float(window_s), clock
        self._seen: dict = {}

    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno != logging.WARNING:
            return True
        key = (record.name, _NUMBER.sub("#", record.getMessage()))
        now = self.clock()
        last = self._seen.get(key)
        if last is not None and now - last < self.window_s:
            return False
        self._seen[key] = now
        return True


class NotForTheOperator(logging.Filter):
    """The terminal shows cellctl's own records only.  Python warnings (``py.warnings``)
    are a developer's business, and a library's records (pymodbus logs a refused
    connection as ERROR with its last 20 frames in hex) say again what cellctl's own
    error or warning already says in the operator's words: both go to the log file."""

    def filter(self, record: logging.LogRecord) -> bool:
        top = record.name.split(".", 1)[0]
        return top in OWN_PACKAGES or top in ("root", "__main__")


class ConsoleFormatter(logging.Formatter):
    """``warning: text`` / ``error: text``; below WARNING also the logger's name.
    Tracebacks only with ``tracebacks`` (``--debug``): the file has them anyway."""

    def __init__(self, tracebacks: bool = False):
        super().__init__()
        self.tracebacks = tracebacks

    def format(self, record: logging.LogRecord) -> str:
        msg = record.getMessage()
        level = record.levelname.lower()
        text = f"{level}: {msg}" if record.levelno >= logging.WARNING else \
            f"{level}: {record.name}: {msg}"
        if record.exc_info and self.tracebacks:
            text += "\n" + self.formatException(record.exc_info)
        return text


class ConsoleHandler(logging.Handler):
    """Log records to the operator, through the :class:`Console` (never into a bar)."""

    def __init__(self, con: Console | None = None, level: int = logging.WARNING):
        super().__init__(level)
        self.con = con or _CONSOLE
        self.setFormatter(ConsoleFormatter(tracebacks=level <= logging.DEBUG))
        if level > logging.DEBUG:        # --debug shows everything
            self.addFilter(NotForTheOperator())
        self.addFilter(OncePerCommand())

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.con.line(self.format(record))
        except Exception:                      # never let logging break the command
            self.handleError(record)


class _OwnDebugLibrariesInfo(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        if record.levelno >= logging.INFO:
            return True
        return record.name.split(".", 1)[0] in OWN_PACKAGES


def setup_logging(console_level: str = "WARNING") -> None:
    """Configure logging for one command: the console handler, warnings captured.

    The root logger passes DEBUG (the file log, when started, keeps it); the
    console shows ``console_level`` and above.  Idempotent: handlers of an earlier
    call are removed first.
    """
    teardown_logging()
    root = logging.getLogger()
    h = ConsoleHandler(level=getattr(logging, console_level))
    setattr(h, _HANDLER_TAG, True)
    root.addHandler(h)
    for name, level in [("", logging.DEBUG)] + [(n, logging.WARNING) for n in CHATTY_LIBRARIES]:
        lg = logging.getLogger(name or None)
        _saved_levels[name] = lg.level
        lg.setLevel(level)
    logging.captureWarnings(True)


def console_handler() -> ConsoleHandler | None:
    """The console handler :func:`setup_logging` installed (a command adds filters)."""
    for h in logging.getLogger().handlers:
        if isinstance(h, ConsoleHandler) and getattr(h, _HANDLER_TAG, False):
            return h
    return None


def start_file_log(path: str | Path, *, level: str = "DEBUG",
                   max_bytes: int = LOG_MAX_BYTES_DEFAULT,
                   backups: int = LOG_BACKUPS_DEFAULT) -> Path | None:
    """Add the rotated log file at ``path`` (folders made); returns the path, or None
    (with a warning) when it cannot be written: a command does not fail for its log."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        h = logging.handlers.RotatingFileHandler(path, maxBytes=int(max_bytes),
                                                 backupCount=int(backups), encoding="utf-8")
    except OSError as exc:
        log.warning("no log file: cannot write %s (%s)", path, exc.strerror or exc)
        return None
    h.setLevel(getattr(logging, level))
    h.setFormatter(logging.Formatter(FILE_FORMAT))
    h.addFilter(_OwnDebugLibrariesInfo())
    setattr(h, _HANDLER_TAG, True)
    logging.getLogger().addHandler(h)
    log.info("log file %s (cellctl %s, pid %d)", path, _version(), os.getpid())
    return path


def _version() -> str:
    try:
        from importlib.metadata import version
        return version("cellctl")
    except Exception:   # not installed (a source tree): no version to report
        return "?"


def teardown_logging() -> None:
    """Remove and close the handlers :func:`setup_logging` / :func:`start_file_log` added."""
    root = logging.getLogger()
    for h in list(root.handlers):
        if getattr(h, _HANDLER_TAG, False):
            root.removeHandler(h)
            h.close()
    for name, level in _saved_levels.items():
        logging.getLogger(name or None).setLevel(level)
    _saved_levels.clear()
    logging.captureWarnings(False)
    _CONSOLE.end_live()


# -- native messages ---------------------------------------------------------------------------
@contextlib.contextmanager
def quiet_native_stderr(what: str = "native code"):
    """Catch what C/C++ code (OpenCV, libjpeg, libtiff) writes to file descriptor 2
    while the block runs and put it into the log (DEBUG) instead of the terminal.

    Yields a list that holds the captured text (one string) after the block, so the
    caller can use it (libjpeg's "Premature end of JPEG file" = a truncated image).
    Use it around short single-threaded calls only: other threads' stderr output
    in that moment lands in the log too.
    """
    captured: list[str] = []
    try:
        saved = os.dup(2)
    except OSError:
        yield captured
        return
    level = _opencv_quiet()
    try:
        with tempfile.TemporaryFile() as tmp:
            try:
                sys.stderr.flush()
            except (AttributeError, ValueError, OSError):
                pass
            os.dup2(tmp.fileno(), 2)
            try:
                yield captured
            finally:
                os.dup2(saved, 2)
                tmp.seek(0)
                text = tmp.read().decode("utf-8", "replace").strip()
                if text:
                    captured.append(text)
                    log.debug("%s said: %s", what, text)
    finally:
        os.close(saved)
        _opencv_restore(level)


def _opencv_quiet():
    try:
        import cv2
        lg = cv2.utils.logging
        old = lg.getLogLevel()
        lg.setLogLevel(lg.LOG_LEVEL_SILENT)
        return old
    except Exception:   # OpenCV without its logging module: nothing to silence
        return None


def _opencv_restore(level) -> None:
    if level is None:
        return
    try:
        import cv2
        cv2.utils.logging.setLogLevel(level)
    except Exception:   # as above
        pass
