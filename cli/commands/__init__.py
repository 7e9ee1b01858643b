"""CLI command groups; each module exposes ``register(subparsers)``.

Sub-commands take ``parents=[COMMON]`` so that ``--quiet`` works after the command name.
"""
import argparse

COMMON = argparse.ArgumentParser(add_help=False)
COMMON.add_argument("--quiet", "-q", action="store_true", help="no progress bars or chatter")
