"""The ``mirrax`` command: one entry point, one module per subcommand.

Each subcommand module exposes ``register(subparsers)``, which adds its parser and sets
``func`` to a callable taking the parsed arguments and returning an exit code. Modules are
imported lazily by name so that ``mirrax model`` does not pay for the web stack.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from robot_agent.commands import CommandError

# Subcommand modules, in the order ``mirrax --help`` lists them.
SUBCOMMANDS: tuple[str, ...] = (
    "robot_agent.commands.model",
    "robot_agent.commands.analyze",
    "robot_agent.commands.agent",
    "robot_agent.commands.servo_emulator",
    "robot_agent.commands.station",
    "robot_agent.commands.demo",
    "robot_agent.commands.record",
    "robot_agent.commands.review",
    "robot_agent.commands.export",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mirrax", description="MIRRAX robot agent and ground station")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except CommandError as exc:
        print(f"mirrax {args.command}: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
