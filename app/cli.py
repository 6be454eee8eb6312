"""The ``gvhc`` command: one parser over the command modules (app/run_commands.py, offline_commands.py,
log_commands.py, gvhc check's and the training's own). Every GvhcError becomes one line on stderr and exit
status 2."""

from __future__ import annotations

import argparse
import sys

from gvhc.app.log_commands import add_log_parsers
from gvhc.app.offline_commands import add_offline_parsers
from gvhc.app.run_commands import add_run_parsers
from gvhc.runtime.errors import GvhcError


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="gvhc", description="GVHC: video to Unitree G1 motion; the runtime.")
    sub = p.add_subparsers(dest="cmd", required=True)
    add_run_parsers(sub)
    add_offline_parsers(sub)
    add_log_parsers(sub)
    from gvhc.robustness.cli import add_check_parser  # argparse only; the check's own imports wait for its command

    add_check_parser(sub)
    from gvhc.probe.cli import add_probe_parser

    add_probe_parser(sub)
    from gvhc.offline.train.cli import add_train_parsers

    add_train_parsers(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.cmd == "assets" and not args.robot:
        args.robot = ["g1_29dof"]
    try:
        return int(args.func(args) or 0)
    except GvhcError as e:
        print(f"gvhc: error: {e}", file=sys.stderr)
        return 2



if __name__ == "__main__":
    sys.exit(main())
