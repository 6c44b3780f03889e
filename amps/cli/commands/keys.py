"""`amps keys`: the credentials and access control of a secured router and its sessions."""

from __future__ import annotations

import argparse
from pathlib import Path

from amps.core.errors import AmpsError
from amps.engine.flags import endpoint, existing_dir, session_id
from amps.services.access import IDENTITIES, TLS_FILES, write_keys


def add(name: str, p: argparse.ArgumentParser) -> dict[str, argparse.ArgumentParser]:
    """The flags of `amps keys`."""
    p.add_argument("folder", type=Path, metavar="DIR", help="folder to write (0700): router.json5, users.txt, SESSION/NAME.json5")
    p.add_argument("--session", dest="sessions", action="append", type=session_id, required=True, metavar="ID",
                   help="a session the router serves (repeatable)")
    p.add_argument("--users-path", metavar="PATH",
                   help="where the router reads users.txt, if not at DIR/users.txt (e.g. its path in a container)")
    p.add_argument("--router-listen", action="append", default=[], type=endpoint, metavar="ENDPOINT",
                   help="endpoints the router listens on, written into router.json5 (repeatable)")
    p.add_argument("--tls", type=existing_dir, metavar="CERTS",
                   help="folder with ca.pem, router.pem, router-key.pem: the router serves TLS (tls/HOST:PORT endpoints) "
                        "and every client checks it against the CA")
    return {name: p}


def cmd_keys(args) -> int:
    if args.folder.exists() and any(args.folder.iterdir()):
        raise AmpsError(f"{args.folder} is not empty: keys are made once, in a new folder")
    if args.tls:
        missing = [f for f in TLS_FILES.values() if not (args.tls / f).is_file()]
        if missing:
            raise AmpsError(f"--tls {args.tls}: no {', '.join(missing)} (README, \"Across hosts\", makes them with openssl)")
    keys = write_keys(args.folder, args.sessions, args.users_path, args.router_listen, args.tls)
    print(f"wrote {keys.router} (router: `amps router --config {keys.router}`) and {keys.users}")
    for sid in args.sessions:
        print(f"  session {sid}: {', '.join(f'{n}.json5' for n in IDENTITIES)} in {keys.folder / sid} "
              f"(`amps up --connect ENDPOINT --credentials {keys.folder / sid}`, or `--config` of each service)")
    return 0


def run(name: str, args, parsers) -> int:
    return cmd_keys(args)
