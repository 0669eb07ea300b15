"""The one error type shared by every layer's command-line commands.

``cloudvision`` commands are contributed by the packages themselves (``client.cli``,
``mapstore.cli``, ``server.cli``, ``models.cli``, ``evaluation.cli``), which sit below the
CLI in the layer diagram (docs/ARCHITECTURE.md). So the error they raise lives here, in a
dependency-free module of the namespace root that any layer may import, and not in
``cloudvision_vps.cli`` (the top layer).
"""
from __future__ import annotations

__all__ = ["CommandError", "UsageError"]


class CommandError(Exception):
    """A user-facing runtime failure: printed as ``error: <message>``, exit code 1."""


class UsageError(CommandError):
    """Bad arguments, or an input file named on the command line that is missing or
    unreadable: printed as ``error: <message>``, exit code 2."""
