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


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (a batch size, a count)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {value}")
    return value


def nonnegative_int(text: str) -> int:
    """argparse type: an integer >= 0 (0 meaning "all" or "none" where the flag says so)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {value}")
    return value
