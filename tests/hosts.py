"""Several hosts on one machine, for the tests and the bench: network namespaces made here (veth
pairs, addresses of their own), one command per host through `ip netns exec`, faults a network
brings (packet loss with iptables' `statistic` match, a link down) and a delaying TCP relay.

    router host  10.R.1.1 --veth-- 10.R.1.2  robot host (environment, recorder)
                 10.R.2.1 --veth-- 10.R.2.2  learner host (learner, teacher, attention)
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass

HOSTS = ("router", "robot", "learner")
PLACES = {"environment": "robot", "recorder": "robot", "learner": "learner", "teacher": "learner", "attention": "learner"}
"""Which host runs which service."""


def why_not() -> str | None:
    if os.geteuid() != 0:
        return "network namespaces need root"
    for tool in ("ip", "iptables", "openssl"):
        if not shutil.which(tool):
            return f"{tool} is missing (`make test` installs Debian's packages for it)"
    return None


def _ip(*args: str) -> None:
    out = subprocess.run(["ip", *args], capture_output=True, text=True)
    if out.returncode:
        raise RuntimeError(f"ip {' '.join(args)}: {out.stderr.strip()}")


@dataclass
class Hosts:
    tag: str
    net: int
    """The second octet of this set's addresses (10.NET.x.y)."""

    def ns(self, host: str) -> str:
        return f"amps{self.tag}-{host}"

    def router_ip(self, host: str) -> str:
        """The router's address on the link to `host` (robot or learner)."""
        return f"10.{self.net}.{1 if host == 'robot' else 2}.1"

    def cmd(self, host: str, *argv: str) -> list[str]:
        return ["ip", "netns", "exec", self.ns(host), *argv]

    def amps(self, host: str, *args: str) -> list[str]:
        return self.cmd(host, sys.executable, "-m", "amps.cli", *map(str, args))

    def link(self, host: str, up: bool) -> None:
        """Take the link between `host` and the router down (or up again)."""
        _ip("-n", self.ns(host), "link", "set", "uplink", "up" if up else "down")

    def loss(self, host: str, p: float) -> None:
        """Drop each packet in and out of `host` with probability p (iptables' statistic match)."""
        for chain in ("INPUT", "OUTPUT"):
            subprocess.run(self.cmd(host, "iptables", "-A", chain, "-m", "statistic", "--mode", "random",
                                    "--probability", str(p), "-j", "DROP"), check=True, capture_output=True)


def _stale() -> None:
    """Remove the hosts of runs that were killed before they could (their pid is gone)."""
    for ns in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split():
        if ns.startswith("amps") and "-" in ns and ns[4:].split("-")[0].split("x")[0].isdigit():
            pid = int(ns[4:].split("-")[0].split("x")[0])
            if not os.path.exists(f"/proc/{pid}"):
                subprocess.run(["ip", "netns", "delete", ns], capture_output=True)


@contextlib.contextmanager
def hosts(tag: str, net: int):
    """The three hosts, removed (with everything in them) at the end. `tag` starts with the pid of
    the process that makes them (then anything): hosts a killed run left behind are removed."""
    _stale()
    h = Hosts(tag, net)
    made = []
    try:
        for host in HOSTS:
            _ip("netns", "add", h.ns(host))
            made.append(h.ns(host))
            _ip("-n", h.ns(host), "link", "set", "lo", "up")
        for i, host in enumerate(("robot", "learner"), start=1):
            _ip("link", "add", f"to-{host}", "netns", h.ns("router"), "type", "veth", "peer", "name", "uplink",
                "netns", h.ns(host))
            _ip("-n", h.ns("router"), "addr", "add", f"10.{net}.{i}.1/24", "dev", f"to-{host}")
            _ip("-n", h.ns(host), "addr", "add", f"10.{net}.{i}.2/24", "dev", "uplink")
            _ip("-n", h.ns("router"), "link", "set", f"to-{host}", "up")
            _ip("-n", h.ns(host), "link", "set", "uplink", "up")
        yield h
    finally:
        for ns in made:  # its veth ends and iptables rules go with it
            subprocess.run(["ip", "netns", "delete", ns], capture_output=True)


# --- a delaying TCP relay (tc netem is not in this kernel) ---

async def _pipe(reader: asyncio.StreamReader, writer: asyncio.StreamWriter, delay: float) -> None:
    """Forward what `reader` gives to `writer`, each chunk `delay` seconds after it came, in order."""
    queue: asyncio.Queue = asyncio.Queue()

    async def later() -> None:
        while True:
            due, data = await queue.get()
            if data is None:
                break
            wait = due - time.monotonic()
            if wait > 0:
                await asyncio.sleep(wait)  # the delay is the fault itself
            writer.write(data)
            await writer.drain()
        writer.close()

    task = asyncio.ensure_future(later())
    try:
        while data := await reader.read(65536):
            queue.put_nowait((time.monotonic() + delay, data))
    finally:
        queue.put_nowait((0.0, None))
        await task


async def _relay(listen: tuple[str, int], target: tuple[str, int], delay: float) -> None:
    async def on_client(r: asyncio.StreamReader, w: asyncio.StreamWriter) -> None:
        try:
            tr, tw = await asyncio.open_connection(*target)
        except OSError:
            w.close()
            return
        await asyncio.gather(_pipe(r, tw, delay), _pipe(tr, w, delay), return_exceptions=True)

    server = await asyncio.start_server(on_client, *listen)
    print(f"relay on {listen[0]}:{listen[1]} -> {target[0]}:{target[1]}, {delay * 1000:g} ms each way", flush=True)
    async with server:
        await server.serve_forever()


def relay_main(argv: list[str]) -> None:
    """`python tests/hosts.py relay LISTEN_HOST LISTEN_PORT TARGET_HOST TARGET_PORT DELAY_S`: run in a host."""
    lh, lp, th, tp, d = argv
    asyncio.run(_relay((lh, int(lp)), (th, int(tp)), float(d)))


def watch_main(argv: list[str]) -> None:
    """`python tests/hosts.py watch ENDPOINT CONFIG KEY`: print the episode of each message on KEY
    as it comes (a test's eyes inside a host), until killed."""
    import signal
    from pathlib import Path

    import zenoh

    from amps.engine.bus import bus_config
    from amps.schemas.messages import decode

    endpoint, config, key = argv
    with zenoh.open(bus_config([endpoint], [], "client", Path(config))) as z:
        z.declare_subscriber(key, lambda s: print(f"episode {decode(s.payload.to_bytes()).header.episode}", flush=True))
        print("watching", flush=True)
        signal.sigwait({signal.SIGTERM, signal.SIGINT})


if __name__ == "__main__":
    {"relay": relay_main, "watch": watch_main}[sys.argv[1]](sys.argv[2:])
