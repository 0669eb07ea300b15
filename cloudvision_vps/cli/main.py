"""Entry point of the ``cloudvision`` command.

Commands are contributed by modules listed in ``COMMAND_MODULES``. Each exposes
``register(cli: CommandTree) -> None`` and must import only light modules at import time
(heavy libraries are imported inside the command functions), so ``cloudvision --help`` is fast
and works with the light install. A command function takes the parsed ``argparse.Namespace``
and returns an exit code (0 on success).

Conventions every command shares (set up here, so a command module needs none of it):

- ``-v``/``-q`` (before or after the command): logging level; ``-q`` also hides progress bars.
- ``args.progress``: whether to draw progress bars (not ``-q``/``--no-progress``, stderr a TTY).
- ``args.json`` (commands that print data): one JSON document (or JSON lines) on stdout.
- Exit codes: 0 ok, 1 runtime failure (``CommandError``, a missing extra, a server answer),
  2 usage (argparse errors, ``UsageError``: bad arguments, missing or unreadable input
  files), 130 interrupted.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from typing import Callable, Sequence

from cloudvision_vps.errors import CommandError, UsageError

COMMAND_MODULES: tuple[str, ...] = (
    "cloudvision_vps.cli.world",
    "cloudvision_vps.mapstore.cli",
    "cloudvision_vps.models.cli",
    "cloudvision_vps.evaluation.cli",
    "cloudvision_vps.server.cli",
    "cloudvision_vps.client.cli",
    "cloudvision_vps.cli.demo",
)

__all__ = ["COMMAND_MODULES", "CommandError", "UsageError", "CommandTree", "build_parser",
           "main", "EXTRA_OF_MODULE"]

EPILOG = """\
exit codes: 0 ok; 1 runtime failure (server error, not found on the server, connection
refused, job failed, nothing localized, a missing extra); 2 usage error (bad arguments, an
input file that is missing or unreadable); 130 interrupted.
environment: CLOUDVISION_URL, CLOUDVISION_API_KEY (client commands), CLOUDVISION_* (serve).
-v/-q work before or after the command: -v debug logs of cloudvision (and one line per HTTP
request), -vv also other libraries' debug logs (HTTP internals stay quiet), -q warnings and
errors only and no progress bars."""

#: Top-level module -> the extra that installs it (for "install the X extra" messages).
EXTRA_OF_MODULE = {
    **dict.fromkeys(("fastapi", "uvicorn", "starlette", "pydantic", "pydantic_settings",
                     "multipart", "python_multipart", "onnxruntime", "faiss",
                     "prometheus_client"), "server"),
    **dict.fromkeys(("open3d", "kiss_icp", "rosbags", "skimage", "matplotlib"), "mapping"),
    **dict.fromkeys(("boto3", "botocore", "psycopg", "psycopg_pool"), "cloud"),
    **dict.fromkeys(("torch", "onnx", "onnxscript"), "train"),
    **dict.fromkeys(("pytest", "yaml", "moto", "schemathesis", "selenium"), "dev"),
}
# libraries whose DEBUG output is noise even at -vv
_CHATTY = ("httpcore", "hpack", "h11", "h2", "urllib3", "botocore", "boto3", "s3transfer",
           "PIL", "matplotlib", "asyncio", "multipart", "python_multipart", "numba")


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Shows a default only when there is one worth showing and the help does not state it
    already (no "(default: None)", no defaults said twice)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if ("default" in text or "%(default)" in text or d is None or d is False
                or d == argparse.SUPPRESS or d == [] or action.nargs == 0
                or isinstance(action, argparse._CountAction)):
            return text
        return f"{text} (default: %(default)s)"


def _common_options(suppress: bool) -> argparse.ArgumentParser:
    """-v/-q/--no-progress, accepted before and after the command name (the subcommand copy
    has SUPPRESS defaults so it does not reset what was given before the command)."""
    p = argparse.ArgumentParser(add_help=False)
    d = argparse.SUPPRESS if suppress else None
    g = p.add_argument_group("logging and progress")
    g.add_argument("-v", "--verbose", action="count", default=d if suppress else 0,
                   help="more logging (-vv: also other libraries' debug logs)")
    g.add_argument("-q", "--quiet", action="count", default=d if suppress else 0,
                   help="warnings and errors only, no progress bars")
    g.add_argument("--no-progress", action="store_true", default=d if suppress else False,
                   help="no progress bars (they are drawn only when stderr is a terminal)")
    return p


class CommandTree:
    """Collects commands; groups (``map``, ``world``, ...) may be shared by several modules."""

    def __init__(self, parser: argparse.ArgumentParser):
        self._root = parser.add_subparsers(dest="command", metavar="COMMAND")
        self._groups: dict[str, argparse._SubParsersAction] = {}
        self._common = _common_options(suppress=True)

    def group(self, name: str, help: str) -> argparse._SubParsersAction:
        if name not in self._groups:
            p = self._root.add_parser(name, help=help, description=help,
                                      formatter_class=HelpFormatter, epilog=EPILOG)
            self._groups[name] = p.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND")
            p.set_defaults(func=lambda args, p=p: (p.print_help(sys.stderr), 2)[1])
        return self._groups[name]

    def command(
        self, name: str, func: Callable[[argparse.Namespace], int], help: str,
        group: str | None = None, group_help: str = "", extra: str | None = None,
    ) -> argparse.ArgumentParser:
        """Add a command. ``extra``: the optional dependency set it needs (named in the
        one-line error when one of its modules is missing)."""
        sub = self.group(group, group_help) if group else self._root
        p = sub.add_parser(name, help=help, description=help, formatter_class=HelpFormatter,
                           parents=[self._common], epilog=EPILOG)
        p.set_defaults(func=func, extra=extra)
        return p


def add_json_flag(p: argparse.ArgumentParser, what: str = "the result") -> None:
    """The ``--json`` flag of a command that prints data."""
    p.add_argument("--json", action="store_true", help=f"print {what} as JSON on stdout")


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("cloudvision-vps")
    except PackageNotFoundError:  # a checkout on sys.path, not installed
        return "unknown (not installed)"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cloudvision", formatter_class=HelpFormatter, epilog=EPILOG,
        description="CloudVision: visual localization of camera-only robots in LiDAR maps.",
        parents=[_common_options(suppress=False)],
    )
    parser.add_argument("--version", action="version", version=f"cloudvision {_version()}")
    tree = CommandTree(parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(tree)
    return parser


def setup_logging(verbosity: int) -> None:
    """-q (-1): warnings and errors; default (0): INFO; -v (1): cloudvision's DEBUG and one
    line per HTTP request; -vv (2): DEBUG of other libraries too, but not the chatty HTTP and
    imaging internals (httpcore, ...); -vvv: everything."""
    logging.basicConfig(format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    root = logging.DEBUG if verbosity >= 2 else logging.INFO if verbosity >= 0 else logging.WARNING
    logging.getLogger().setLevel(root)
    logging.getLogger("cloudvision_vps").setLevel(logging.DEBUG if verbosity >= 1 else root)
    logging.getLogger("httpx").setLevel(logging.INFO if verbosity >= 1 else logging.WARNING)
    for name in _CHATTY:
        logging.getLogger(name).setLevel(logging.NOTSET if verbosity >= 3 else logging.WARNING)


def _missing_extra(exc: ModuleNotFoundError, args: argparse.Namespace) -> str | None:
    top = (exc.name or "").split(".")[0]
    if not top or top == "cloudvision_vps":
        return None  # our own module missing: a bug or a broken install, keep the traceback
    extra = EXTRA_OF_MODULE.get(top) or getattr(args, "extra", None)
    if extra is None:
        return None
    cmd = " ".join(x for x in (getattr(args, "command", None),
                               getattr(args, f"{getattr(args, 'command', '')}_command", None)) if x)
    return (f"error: `cloudvision {cmd}` needs the {extra!r} extra (module {top!r} is not "
            f"installed): pip install 'cloudvision-vps[{extra}]'")


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    verbosity = (args.verbose or 0) - (args.quiet or 0)
    args.verbose, args.quiet = max(verbosity, 0), verbosity < 0
    args.progress = not (args.quiet or args.no_progress) and sys.stderr.isatty()
    setup_logging(verbosity)
    if not getattr(args, "func", None):
        parser.print_help(sys.stderr)
        return 2
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except CommandError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except ModuleNotFoundError as exc:
        message = _missing_extra(exc, args)
        if message is None:
            raise
        print(message, file=sys.stderr)
        return 1
    except ImportError as exc:  # a library's own "X is needed: pip install ..." message
        if "pip install" not in str(exc):
            raise
        print(f"error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # `cloudvision ... | head`: the reader left, which is fine
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # no second error when Python flushes stdout
        return 0
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
