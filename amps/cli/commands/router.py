"""`amps router`: a standalone Zenoh router for several sessions or hosts."""

from __future__ import annotations

import argparse

from amps.engine.flags import DEFAULT_ROUTER, endpoint, existing_file
from amps.services.launcher import router


def add(name: str, p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The flags of `amps router`."""
    p.add_argument("--listen", action="append", default=[], type=endpoint, metavar="ENDPOINT",
                   help=f"default: the --config file's endpoints, else {DEFAULT_ROUTER}")
    p.add_argument("--config", dest="zenoh_config", type=existing_file, metavar="FILE",
                   help="a Zenoh router config, e.g. DIR/router.json5 of `amps keys` (authentication, access control)")
    return {name: p}


def cmd_router(args) -> int:
    # The endpoints: --listen, else the config file's (`amps keys --router-listen`), else the default.
    return router(args.listen, args.zenoh_config)


def run(name: str, args, parsers) -> int:
    return cmd_router(args)
