"""``sim-bridge`` command line."""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="sim-bridge")
    parser.add_subparsers(dest="command", required=True).add_parser("run")
    parser.parse_args(argv)
    return 2


if __name__ == "__main__":
    sys.exit(main())
