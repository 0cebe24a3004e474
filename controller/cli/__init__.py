"""The ``cellctl`` command line.

Each sub-command group lives in its own module in this package and exposes
``register(subparsers)``; :data:`COMMAND_MODULES` lists them in help order.
Logging and the terminal are configured here once per command
(:mod:`controller.console`).  Every command ends with one of the exit codes
of :data:`EXIT_CODES` (also in ``cellctl --help`` and the README); an error
reaches the operator as one line (``cellctl: error: ...``), never a
traceback, and with ``--json`` also as one JSON object on stdout.
``--debug`` shows tracebacks for developers.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import select
import sys
import textwrap

from cellctl.errors import CellError
from controller.cli.common import OutputClosed, print_json
from controller.console import console, setup_logging, teardown_logging
from controller.memory import limit_malloc_arenas

log = logging.getLogger(__name__)

COMMAND_MODULES = (
    "controller.cli.config_cmd",
    "controller.cli.sim_cmd",
    "controller.cli.robot_cmd",
    "controller.cli.plc_cmd",
    "controller.cli.vision_cmd",
    "controller.cli.optics_cmd",
    "controller.cli.calibrate_cmd",
    "controller.cli.run_cmd",
    "controller.cli.opcua_cmd",
    "controller.cli.hmi_cmd",
    "controller.cli.log_cmd",
    "controller.cli.diagram_cmd",
)

EXIT_OK, EXIT_FAILED, EXIT_ERROR, EXIT_INTERRUPTED = 0, 1, 2, 130

#: the one table of exit codes (README "Exit codes" repeats it; a test keeps them equal)
EXIT_CODES = (
    (EXIT_OK, "done"),
    (EXIT_FAILED, "done, but some items of a batch failed: images a vision or optics command "
                  "could not read, cycles of `cellctl run` that faulted, a camera that failed "
                  "its calibration verdict, a depth-of-field check that failed"),
    (EXIT_ERROR, "usage, config, file or device error (one line on stderr that names the "
                 "file, key or device)"),
    (EXIT_INTERRUPTED, "interrupted: Ctrl-C (SIGTERM too for `cellctl run`, after the "
                       "cycle in progress has ended cleanly), or a wizard step the operator "
                       "declined"),
)


def exit_code_table(width: int = 88) -> str:
    """The table for ``cellctl --help`` (and the README)."""
    head = textwrap.wrap("exit codes, the same with and without --json (with --json an "
                         "error is also one JSON object on stdout):", width)
    lines = list(head)
    for code, text in EXIT_CODES:
        lines += textwrap.wrap(text, width, initial_indent=f"  {code:<5}",
                               subsequent_indent=" " * 7)
    return "\n".join(lines)


class UsageError(Exception):
    """argparse found the command line malformed (exit 2)."""

    def __init__(self, message: str, usage: str):
        super().__init__(message)
        self.usage = usage


class _Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors return exit code 2 through :func:`main`
    (and a JSON object with ``--json``) instead of leaving by SystemExit."""

    def error(self, message: str):
        raise UsageError(f"{self.prog}: error: {message}", self.format_usage())


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="cellctl", description="Robot-vision assembly cell controller "
                     "(diffuser-plate assembly, drip-chamber picking).",
                     epilog=exit_code_table(), formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--debug", action="store_true",
                        help="show DEBUG log lines and tracebacks on the terminal")
    parser.add_argument("--log-level", default=None,
                        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
                        help="lowest level shown on the terminal (default WARNING; the log "
                             "file under the data folder keeps DEBUG)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # group not built (yet) in this checkout
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    argv = _protect_negative_values(argv)
    wants_json = "--json" in argv
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except UsageError as exc:
        sys.stderr.write(f"{exc.usage}{exc}\n")
        if wants_json:
            _json_error(str(exc), "UsageError", EXIT_ERROR)
        return EXIT_ERROR
    setup_logging(args.log_level or ("DEBUG" if args.debug else "WARNING"))
    try:
        return _dispatch(parser, args, wants_json=bool(getattr(args, "json", False)))
    finally:
        teardown_logging()


def _dispatch(parser, args, wants_json: bool) -> int:
    limit_malloc_arenas()
    if not getattr(args, "func", None):
        parser.print_help()
        return EXIT_ERROR
    try:
        rc = args.func(args)
    except OutputClosed:
        return _output_closed()
    except BrokenPipeError:
        if _stdout_closed():
            return _output_closed()
        return _internal_error(args, wants_json)
    except CellError as exc:
        log.debug("failed", exc_info=True)
        _error_line(f"error: {exc}")
        if wants_json:
            _json_error(str(exc), type(exc).__name__, _code_for(exc),
                        getattr(exc, "json_context", None))
        return _code_for(exc)
    except KeyboardInterrupt:
        _error_line("interrupted")
        if wants_json:
            _json_error("interrupted", "KeyboardInterrupt", EXIT_INTERRUPTED)
        return EXIT_INTERRUPTED
    except Exception:  # last resort: still no traceback for the operator
        if args.debug:
            raise
        return _internal_error(args, wants_json)
    return EXIT_OK if rc is None else int(rc)


def _code_for(exc: CellError) -> int:
    from controller.wizard_ui import Interrupted
    return EXIT_INTERRUPTED if isinstance(exc, Interrupted) else EXIT_ERROR


def _error_line(text: str) -> None:
    console().end_live()
    try:
        sys.stderr.write(f"cellctl: {text}\n")
        sys.stderr.flush()
    except (OSError, ValueError):
        pass


def _json_error(message: str, kind: str, code: int, context: dict | None = None) -> None:
    """The error as one JSON object on stdout (``--json``): ``error``, ``error_type``,
    ``exit_code``, and what the command adds (``robot status``: ``robot``, ``connected``)."""
    try:
        print_json({**(context or {}), "error": message, "error_type": kind, "exit_code": code})
    except OutputClosed:
        pass


def _internal_error(args, wants_json: bool) -> int:
    exc = sys.exc_info()[1]
    log.error("internal error", exc_info=True)   # the traceback goes to the log file
    _error_line(f"internal error: {type(exc).__name__}: {exc} (run with --debug for details)")
    if wants_json:
        _json_error(f"internal error: {type(exc).__name__}: {exc}", type(exc).__name__,
                    EXIT_ERROR)
    return EXIT_ERROR


def _stdout_closed() -> bool:
    """True when stdout is a pipe whose reader has gone (``| head -1``)."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, ValueError, OSError):
        return False
    p = select.poll()
    p.register(fd, select.POLLOUT)
    return any(ev & (select.POLLERR | select.POLLHUP) for _, ev in p.poll(0))


def _output_closed() -> int:
    """The reader of our output left: end quietly, done (exit 0).  Point stdout at
    /dev/null so the interpreter's flush at exit does not complain again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (AttributeError, ValueError, OSError):
        pass
    return EXIT_OK


def _protect_negative_values(argv: list[str]) -> list[str]:
    """Join ``--opt -10,10`` into ``--opt=-10,10`` so argparse does not take
    a negative number list for an option."""
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        if (a.startswith("--") and "=" not in a and i + 1 < len(argv)
                and _looks_negative_number(argv[i + 1])):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _looks_negative_number(s: str) -> bool:
    if not s.startswith("-") or len(s) < 2:
        return False
    try:
        [float(x) for x in s.split(",")]
    except ValueError:
        return False
    return True


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
