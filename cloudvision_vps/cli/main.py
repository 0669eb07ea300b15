"""Entry point of the ``cloudvision`` command.

Commands are contributed by modules listed in ``COMMAND_MODULES``. Each exposes
``register(cli: CommandTree) -> None`` and must import only light modules at import time
(heavy libraries are imported inside the command functions), so ``cloudvision --help`` is fast
and works with the light install. A command function takes the parsed ``argparse.Namespace``
and returns an exit code (0 on success).
"""
from __future__ import annotations

import argparse
import importlib
import logging
import sys
from typing import Callable, Sequence

from cloudvision_vps.errors import CommandError

COMMAND_MODULES: tuple[str, ...] = (
    "cloudvision_vps.cli.world",
    "cloudvision_vps.mapstore.cli",
    "cloudvision_vps.models.cli",
    "cloudvision_vps.evaluation.cli",
    "cloudvision_vps.server.cli",
    "cloudvision_vps.client.cli",
    "cloudvision_vps.cli.demo",
)

__all__ = ["COMMAND_MODULES", "CommandError", "CommandTree", "build_parser", "main"]


class CommandTree:
    """Collects commands; groups (``map``, ``world``, ...) may be shared by several modules."""

    def __init__(self, parser: argparse.ArgumentParser):
        self._root = parser.add_subparsers(dest="command", metavar="COMMAND")
        self._groups: dict[str, argparse._SubParsersAction] = {}

    def group(self, name: str, help: str) -> argparse._SubParsersAction:
        if name not in self._groups:
            p = self._root.add_parser(name, help=help, description=help)
            self._groups[name] = p.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND")
            p.set_defaults(func=lambda args, p=p: (p.print_help(), 2)[1])
        return self._groups[name]

    def command(
        self, name: str, func: Callable[[argparse.Namespace], int], help: str,
        group: str | None = None, group_help: str = "",
    ) -> argparse.ArgumentParser:
        sub = self.group(group, group_help) if group else self._root
        p = sub.add_parser(name, help=help, description=help,
                           formatter_class=argparse.ArgumentDefaultsHelpFormatter)
        p.set_defaults(func=func)
        return p


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="cloudvision",
        description="CloudVision: visual localization of camera-only robots in LiDAR maps.",
    )
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more logging")
    tree = CommandTree(parser)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(tree)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.WARNING - 10 * min(args.verbose, 2) if args.verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except CommandError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
