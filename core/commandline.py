"""argparse pieces that every front end's commands share (the CLI's and the sim cell's).

Sub-commands take ``parents=[COMMON]`` so that ``--quiet`` works after the command name.
"""
import argparse

COMMON = argparse.ArgumentParser(add_help=False)
COMMON.add_argument("--quiet", "-q", action="store_true", help="no progress bars or chatter")


def int_at_least(minimum: int, name: str):
    """argparse type: an integer >= ``minimum`` (errors name the option)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"{name} must be >= {minimum}, got {v}")
        return v
    return parse
