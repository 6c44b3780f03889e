"""Who may say what on a session's bus, with Zenoh's own security (docs/design.md, "Security").

Every service authenticates to the router with a user name and password of its own (Zenoh's
usrpwd authentication) and one Zenoh session id (the `id` of its client config), and the router's
access control lets each (user, id) put only on its own service's keys and subscribe only to
what that service consumes. A second login with the same credentials is another session id
(denied everything) or the same one (Zenoh refuses a second session of one id while the first
is connected), so what arrives on a service's key came from its one login. Services are Zenoh clients of
the router, so every message passes the router's rules (peers would open links to each other that
the router never sees).

The rules are derived from the nodes' declared inputs and the message topics (one source of truth
with the in-process wiring): a key names its publishing service, `amps/<session>/<service>/<topic>`.
"""

from __future__ import annotations

import base64
import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from amps.core.errors import ConfigError
from amps.engine.bus import LIVELINESS, READY, ROUTER_LIMITS
from amps.engine.topology import SERVICES, TOPOLOGY
from amps.schemas.messages import ServiceReport, key_expr
from amps.services.runtime import CONFIG

MONITOR = "monitor"
"""The observer's identity (`amps up` joining an external router, `amps watch`): it may hear all of
its session and say nothing."""
IDENTITIES = (*SERVICES, MONITOR)
ALL_MESSAGES = ("put", "delete", "declare_subscriber", "declare_queryable", "query", "reply",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber")
"""Every message kind Zenoh's access control filters."""


def username(sid: str, identity: str) -> str:
    """The Zenoh user of one service of one session (several sessions may share a router)."""
    return f"{identity}@{sid}"


def check_identity(user: str | None, name: str, sid: str) -> None:
    """A service's credentials must be its own (`amps keys` writes NAME@SESSION): a teacher given the
    learner's file would be refused by access control on every key it publishes, silently."""
    if user is None:
        return
    if user != username(sid, name):
        raise ConfigError(f"--config holds the credentials of {user}, not of this service ({username(sid, name)}): "
                          f"give each service its own file of `amps keys` (SESSION/{name}.json5)")


def publishes(sid: str, name: str) -> list[str]:
    """The keys service `name` puts on: its outputs (amps.engine.topology), its report under its own name."""
    if name == MONITOR:
        return []
    return [key_expr(sid, t, name) if t is ServiceReport else key_expr(sid, t) for t in TOPOLOGY[name].outputs]


def subscribes(sid: str, name: str) -> list[str]:
    """The keys service `name` subscribes to: the inputs of every core it may run (amps.engine.topology),
    and the session's end; the recorder all of the session."""
    if name == MONITOR or name == "recorder":  # an observer (amps up's summary, amps watch) may hear all of its session
        return [f"amps/{sid}/**"]
    return sorted({key_expr(sid, t) for t in TOPOLOGY[name].inputs})


def ingress_rules(sid: str, name: str) -> list[dict]:
    """What the router accepts from service `name` of session `sid` (everything else is denied)."""
    rules = []

    def allow(what: str, messages: list[str], keys: list[str]) -> None:
        if keys:
            rules.append({"id": f"{sid}.{name}.{what}", "permission": "allow", "flows": ["ingress"],
                          "messages": messages, "key_exprs": keys})

    allow("put", ["put"], publishes(sid, name))
    allow("sub", ["declare_subscriber"], subscribes(sid, name))
    if name == MONITOR:  # `amps watch` says it is there (for `amps replay play --wait-for watch`)
        allow("token", ["liveliness_token"], [LIVELINESS.format(session=sid, service="watch")])
        return rules
    alive, ready = (t.format(session=sid, service=name) for t in (LIVELINESS, READY))
    allow("token", ["liveliness_token"], [alive, ready])
    allow("watch", ["declare_liveliness_subscriber", "liveliness_query"],
          [LIVELINESS.format(session=sid, service="*"), READY.format(session=sid, service="*")])
    if name != "recorder":
        config = CONFIG.format(session=sid, service=name)
        allow("config", ["declare_queryable", "reply"], [config])
    if name == "environment":  # it asks every other service for its config at start
        allow("ask", ["query"], [CONFIG.format(session=sid, service=s) for s in SERVICES if s not in ("environment", "recorder")])
    return rules


def zenoh_id() -> str:
    """A fresh Zenoh session id: 16 random bytes in hex, the first non-zero (Zenoh's id is a
    non-zero number of at most 16 bytes, written in hex without leading zeros)."""
    while True:
        zid = secrets.token_hex(16)
        if zid[0] != "0":
            return zid


def access_control(sids: list[str], ids: dict[tuple[str, str], str] | None = None) -> dict:
    """The router's `access_control` section for sessions `sids`: deny by default; per identity,
    its ingress rules; to every identity of a session, whatever the router routes to it on that
    session's keys (what reaches a client is only what it subscribed to or asked for). `ids`
    binds a (session, service) to one Zenoh session id: its rules are for that user *and* that id
    (a subject of both), so another login with the same credentials gets nothing in. The observer
    is bound to none: several may watch at once, and it may say nothing but that it watches."""
    ids = ids or {}
    rules, subjects, policies = [], [], []
    for sid in sids:
        deliver = f"{sid}.deliver"
        rules.append({"id": deliver, "permission": "allow", "flows": ["egress"], "messages": list(ALL_MESSAGES),
                      "key_exprs": [f"amps/{sid}/**"]})
        for name in IDENTITIES:
            subject = username(sid, name)
            own = ingress_rules(sid, name)
            rules += own
            subjects.append({"id": subject, "usernames": [subject],
                             **({"zids": [ids[sid, name]]} if (sid, name) in ids else {})})
            policies.append({"id": subject, "rules": [r["id"] for r in own] + [deliver], "subjects": [subject]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects, "policies": policies}


@dataclass(frozen=True)
class Keys:
    """The files of one secured bus (`amps keys DIR`, or the private folder of `amps up`)."""

    folder: Path

    @property
    def router(self) -> Path:
        return self.folder / "router.json5"

    @property
    def users(self) -> Path:
        return self.folder / "users.txt"

    def session(self, sid: str) -> Credentials:
        return Credentials(self.folder / sid)


@dataclass(frozen=True)
class Credentials:
    """One session's folder of client configs, one per identity (DIR/SESSION of `amps keys`)."""

    folder: Path

    def client(self, identity: str) -> Path:
        """The Zenoh config file of one identity: client mode, its user and password."""
        return self.folder / f"{identity}.json5"


def _private(path: Path, text: str) -> None:
    """Write `text` to `path` readable by its owner only (created 0600, never wider for a moment)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


TLS_FILES = {"ca": "ca.pem", "certificate": "router.pem", "key": "router-key.pem"}
"""What `--tls DIR` holds: the certificate authority, the router's certificate and its private key
(README, "Across hosts": the openssl commands that make them)."""


def _base64(path: Path) -> str:
    return base64.b64encode(path.read_bytes()).decode()


def write_keys(folder: Path, sids: list[str], users_path: str | None = None, listen: list[str] = (),
               tls: Path | None = None) -> Keys:
    """Generate a password per identity and session and write: the router's config (its dictionary
    of users, access control for `sids`), the dictionary, and one client config per identity.

    The folder is 0700 and every file 0600: the passwords are never on a command line and never in
    a file another user can read. `users_path` is where the router will find the dictionary (in a
    container, its mount point), by default the file written here; `listen`, the router's endpoints
    (else the router's default or its --listen). With `tls`, a folder of TLS_FILES: the router
    gets its certificate and key and every client the authority to check it by, each inside the
    config (base64), so a client's one file is all it needs on another host. Each service's client
    config names its Zenoh session id, and the router's rules are for that id alone (access_control)."""
    keys = Keys(folder)
    ids = {(sid, name): zenoh_id() for sid in sids for name in SERVICES}
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    os.chmod(folder, 0o700)
    lines = []
    for sid in sids:
        (folder / sid).mkdir(exist_ok=True, mode=0o700)
        for name in IDENTITIES:
            user, password = username(sid, name), secrets.token_urlsafe(24)
            lines.append(f"{user}:{password}\n")
            transport = {"auth": {"usrpwd": {"user": user, "password": password}}}
            if tls:
                transport["link"] = {"tls": {"root_ca_certificate_base64": _base64(tls / TLS_FILES["ca"])}}
            _private(keys.session(sid).client(name), json.dumps({
                **({"id": ids[sid, name]} if (sid, name) in ids else {}),
                "mode": "client",
                "scouting": {"multicast": {"enabled": False}},
                "transport": transport,
            }, indent=2) + "\n")
    _private(keys.users, "".join(lines))
    _private(keys.router, json.dumps({
        "mode": "router",
        **({"listen": {"endpoints": list(listen)}} if listen else {}),
        "scouting": {"multicast": {"enabled": False}},
        "transport": {
            "unicast": dict(ROUTER_LIMITS),  # (amps router applies them too; a plain zenohd reads them here)
            "auth": {"usrpwd": {"dictionary_file": users_path or str(keys.users.resolve())}},
            **({"link": {"tls": {"listen_certificate_base64": _base64(tls / TLS_FILES["certificate"]),
                                 "listen_private_key_base64": _base64(tls / TLS_FILES["key"])}}} if tls else {}),
        },
        "access_control": access_control(sids, ids),
    }, indent=2) + "\n")
    return keys
