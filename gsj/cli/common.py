"""Argument helpers shared by the subcommands (parsing only)."""

from __future__ import annotations

import argparse

from gsj import configlib


def add_config_argument(parser: argparse.ArgumentParser, default: str) -> None:
    """``--config FILE.py[:preset]``; ``--config.a.b=v`` overrides are collected by main."""
    parser.add_argument(
        "--config", default=default,
        help=f"config file and preset (default {default}); override single values with --config.KEY=VALUE")


def config_from_args(args: argparse.Namespace):
    """The locked ConfigDict of ``args.config`` with ``args.config_overrides`` applied."""
    cfg = configlib.load_config(args.config)
    return configlib.apply_overrides(cfg, getattr(args, "config_overrides", {}), source=args.config)


def _int_at_least(minimum: int, wording: str):
    """An argparse type accepting integers >= ``minimum``; ``wording`` names the range in errors."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {wording}, got {text!r}") from None
        if value < minimum:
            raise argparse.ArgumentTypeError(f"must be {wording}, got {value}")
        return value
    return parse


#: argparse type: an integer >= 1 (a batch size, a count).
positive_int = _int_at_least(1, "a positive integer")
#: argparse type: an integer >= 0 (0 meaning "all" or "none" where the flag says so).
nonnegative_int = _int_at_least(0, "an integer >= 0")
