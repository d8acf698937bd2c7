"""The ``limbd`` command line: argument parsing and the mapping of errors to exit codes.

Verbs live in ``limbd.commands.<verb>`` and are imported lazily. Exit codes (DESIGN.md):
0 ok, 2 bad usage or config (one line on stderr, no traceback), 1 runtime failure.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from limbd import __version__
from limbd.errors import LimbdError
from limbd.host.blas_threads import use_one_blas_thread
from limbd.host.gc_tuning import imports_without_collector

VERBS: dict[str, str] = {
    "run": "the daemon: device -> estimator -> Zenoh + MCAP",
    "demo": "emulated Xbus Master + daemon, with a live one-line summary",
    "sim": "only the emulated Xbus Master on a pty",
    "probe": "bring a device up and print what is on the bus",
    "echo": "subscribe and print live messages",
    "replay": "republish a recording on Zenoh at its recorded pace",
    "process": "re-run the estimator over a recording (.mcap or .mtb)",
    "info": "summary of a recording",
    "report": "the gait report of a session: HTML (+ CSV, JSON); two files: left/right symmetry",
    "export": "a session for OpenSim OpenSense (.sto + setup files) or as C3D (.c3d)",
    "decode": "raw XBus stream / .mtb -> one JSON object per line",
    "record": "the lab's central recorder: every daemon reachable on Zenoh, one MCAP per daemon session",
}

#: verbs that run for hours, whose heap must not creep (see ``limbd.host.malloc_tuning``)
LONG_RUNNING = frozenset({"run", "demo", "record"})
#: verbs that open Zenoh sessions: they end with ``exit_now`` (no interpreter finalisation, which
#: races zenoh's native threads and can abort a clean exit: see ``limbd.commands.run.exit_now``)
ZENOH_VERBS = frozenset({"run", "demo", "echo", "replay", "record"})


class _Parser(argparse.ArgumentParser):
    """argparse exits with 2 on bad usage already; keep its message to one line."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {message}\n")


class _VersionAction(argparse.Action):
    """``--version``: limbd's version and whether its hot path runs compiled (``limbd/hot_path.py``),
    worked out only when asked (it imports the estimator: no cost to every other command)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kwargs: object) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS,
                         help="show limbd's version and build, and exit")

    def __call__(self, parser: argparse.ArgumentParser, *_args: object) -> None:
        from limbd.hot_path import HOT_PATH_MODULES, compiled_modules

        n = len(compiled_modules())
        build = (f"hot path compiled ({n} of {len(HOT_PATH_MODULES)} modules)" if n
                 else "pure Python (pip install . compiles the hot path where a C compiler is)")
        print(f"limbd {__version__}, {build}")  # on stdout, as argparse's own version action
        parser.exit(0)


def build_parser(verbs: Sequence[str] | None = None) -> argparse.ArgumentParser:
    """The parser, with full arguments only for ``verbs`` (all others are listed for --help)."""
    parser = _Parser(prog="limbd", description="Wearable gait acquisition daemon for Xsens MTx + Xbus Master.")
    parser.add_argument("--version", action=_VersionAction)
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv: debug)")
    sub = parser.add_subparsers(dest="verb", metavar="VERB", parser_class=_Parser)
    sub.required = True
    for verb in VERBS:
        if verbs is not None and verb in verbs:
            module = _load(verb)
            p = sub.add_parser(verb, help=VERBS[verb], description=module.__doc__)
            module.add_arguments(p)
            p.set_defaults(_module=module)
        else:
            sub.add_parser(verb, help=VERBS[verb])
    return parser


def _load(verb: str):
    return importlib.import_module(f"limbd.commands.{verb}")


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # Only build the sub-parser of the verb asked for: importing every verb would load zenoh
    # and mcap for a plain `limbd decode`.
    chosen = next((a for a in argv if a in VERBS), None)
    use_one_blas_thread()  # before any verb imports numpy (limbd.host.blas_threads says why)
    if chosen in LONG_RUNNING:  # before the verb's imports: what they allocate stays for hours
        from limbd.host.malloc_tuning import fix_mmap_threshold  # here: ctypes is 10 ms of start-up

        fix_mmap_threshold()
    with imports_without_collector():  # the verb's imports (limbd.host.gc_tuning says why)
        parser = build_parser([chosen] if chosen else [])
    args = parser.parse_args(argv)
    _configure_logging(args._module, args.verbose)
    code = _dispatch(args)
    if args.verb in ZENOH_VERBS:
        from limbd.commands.run import exit_now

        exit_now(code)
    return code


def _configure_logging(module: object, verbose: int) -> None:
    """The daemon logs its life (its ``LOG_LEVEL``, INFO, to the journal); interactive verbs only
    warnings, unless ``-v``.

    A verb none of whose modules logs (``process``, ``info``, ``report``, ``decode``: nothing they
    imported uses ``logging``) leaves ``logging`` unimported, 5 ms of its start-up (issue 25): a
    module it imports later (``process --out``'s recorder) still has its warnings and errors on
    stderr, through ``logging``'s last resort, as the bare message.
    """
    base = getattr(module, "LOG_LEVEL", None)
    if base is None and not verbose and "logging" not in sys.modules:
        return
    import logging

    logging.basicConfig(
        level=max(logging.DEBUG, (logging.WARNING if base is None else base) - 10 * verbose),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )


def _dispatch(args: argparse.Namespace) -> int:
    """Run the verb; its errors become one stderr line and an exit code."""
    try:
        return int(args._module.run(args) or 0)
    except LimbdError as exc:
        print(f"limbd {args.verb}: {exc}", file=sys.stderr)
        return exc.exit_code
    except KeyboardInterrupt:
        return 130
    except BrokenPipeError:
        # `limbd decode x.mtb | head` is a normal use; don't print a traceback for it.
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
