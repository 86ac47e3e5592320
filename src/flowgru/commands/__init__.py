"""One module per ``flowgru`` sub-command, each with ``register(subparsers, name, help)``."""

from __future__ import annotations

import argparse


def add_command(
    subparsers, name: str, help_text: str, epilog: str | None = None
) -> argparse.ArgumentParser:
    """The parser of a sub-command whose ``epilog`` keeps its own line breaks."""
    return subparsers.add_parser(
        name,
        help=help_text,
        description=help_text,
        epilog=epilog,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
