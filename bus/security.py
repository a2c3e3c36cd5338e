"""The secure profile's Zenoh settings: mutual TLS or user/password, and access control.

Pure: from a key folder's layout (made by ``deploy.secure``), a node name and the run
configuration, build the JSON5 configuration a node loads with ``--zenoh-config``.

Access control is enforced on the world's listening session (the hub of the star: every
other node connects to it), default deny, by certificate common name (``mtls``) or by
user name (``usrpwd``). What each subject may do (``flows`` as the world sees them:
``ingress`` from the node, ``egress`` to it):

- ``agent-<i>``: put its own ``cmd`` and ``telemetry`` and the shared ``event`` key
  (its ``agent-drops``); subscribe to its own ``sensor`` and ``world/run``, and query
  ``world/run`` (an agent started without ``--config`` asks it); declare its own
  liveliness token; watch the world's token.
- ``recorder``: subscribe to everything of the run (data and tokens); put ``event`` (its
  own events) and ``recorder/flushed`` (its progress); declare its own token.
- ``viewer``: subscribe to everything, put nothing.
- ``bridge`` (the ROS 2 bridge of real rovers): put ``pose``, subscribe to ``cmd_vel``.
- anyone else with a certificate of the CA (``replay``, an agent index beyond N): nothing.

Zenoh cannot look inside a payload, so an agent may put any event kind on ``event``: a
``run-end`` or ``run-summary`` from an agent is refused by the recorder instead, which
keeps only world events that carry the world's HMAC tag (``bus.signing``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus import keys
from bus.errors import BusError

AUTHS = ("mtls", "usrpwd")
PROFILES = ("plain", "secure")


class SecurityError(BusError, ValueError):
    """A secure-profile setting that cannot be built; the message names it."""


# -- the key folder's layout (deploy.secure writes it) --------------------------------


def ca_file(folder: str | Path) -> Path:
    return Path(folder) / "ca.pem"


def ca_key_file(folder: str | Path) -> Path:
    return Path(folder) / "ca" / "ca-key.pem"


def dictionary_file(folder: str | Path) -> Path:
    return Path(folder) / "dictionary.txt"


@dataclass(frozen=True)
class NodeFiles:
    """Where one node's credentials are."""

    name: str
    cert: Path
    key: Path
    password: Path


def node_files(folder: str | Path, name: str) -> NodeFiles:
    base = Path(folder) / "nodes" / name
    return NodeFiles(name, base / "cert.pem", base / "key.pem", base / "password")


# -- access control -------------------------------------------------------------------

_PUB_IN = ("put",)
_SUB_IN = ("declare_subscriber",)
_TOKEN_IN = ("liveliness_token",)
_WATCH_IN = ("declare_liveliness_subscriber", "liveliness_query")
_TOKEN_OUT = ("liveliness_token", "reply")


def _rule(rid: str, messages: tuple[str, ...], flow: str, key_exprs: list[str]) -> dict[str, Any]:
    return {
        "id": rid,
        "messages": list(messages),
        "flows": [flow],
        "permission": "allow",
        "key_exprs": key_exprs,
    }


def _grants(
    rid: str,
    *,
    put: tuple[str, ...] | list[str] = (),
    sub: tuple[str, ...] | list[str] = (),
    token: tuple[str, ...] | list[str] = (),
    watch: tuple[str, ...] | list[str] = (),
    matching: str = "",
    ask: tuple[str, ...] | list[str] = (),
) -> list[dict[str, Any]]:
    """Rules letting a subject put on ``put``, subscribe to ``sub``, declare tokens
    ``token`` and watch tokens ``watch``: ingress of its own messages, egress of what
    answers them (samples it subscribed to, subscriptions matching its puts, tokens).
    ``matching``: the key expression of the subscriptions the node may learn of, for its
    puts (a client sends a put only where it knows of a subscriber, and the recorder's
    subscription is the whole run: without it, telemetry would never leave an agent).
    ``ask``: keys it may query (the world's ``world/run`` queryable answers)."""
    rules = []
    if put:
        rules.append(_rule(f"{rid}/put", _PUB_IN, "ingress", list(put)))
        rules.append(_rule(f"{rid}/put-matching", _SUB_IN, "egress", [matching or put[0]]))
    if sub:
        rules.append(_rule(f"{rid}/sub", _SUB_IN, "ingress", list(sub)))
        rules.append(_rule(f"{rid}/samples", _PUB_IN, "egress", list(sub)))
    if token:
        rules.append(_rule(f"{rid}/token", _TOKEN_IN, "ingress", list(token)))
    if watch:
        rules.append(_rule(f"{rid}/watch", _WATCH_IN, "ingress", list(watch)))
        rules.append(_rule(f"{rid}/tokens", _TOKEN_OUT, "egress", list(watch)))
    if ask:
        rules.append(_rule(f"{rid}/ask", ("query",), "ingress", list(ask)))
        rules.append(_rule(f"{rid}/answers", ("reply", "declare_queryable"), "egress", list(ask)))
    return rules


def role_grants(run: str, name: str, n_agents: int) -> list[dict[str, Any]]:
    """The allow rules of node ``name`` in run ``run``; [] for a node granted nothing."""
    keys.check_run(run)
    everything = keys.everything(run)
    alive = f"{keys.PREFIX}/{run}/alive/**"
    if name.startswith("agent-"):
        index = name.removeprefix("agent-")
        if not index.isdigit() or int(index) >= n_agents or str(int(index)) != index:
            return []
        i = int(index)
        return _grants(
            name,
            put=[keys.cmd(run, i), keys.telemetry(run, i), keys.event(run)],
            sub=[keys.sensor(run, i), keys.world_run(run), keys.event(run)],  # run-end
            token=[keys.agent_token(run, i)],
            watch=[keys.world_token(run)],
            matching=everything,
            ask=[keys.world_run(run)],
        )
    if name == "recorder":
        return _grants(
            name,
            put=[keys.event(run), keys.recorder_flushed(run)],
            sub=[everything],
            token=[keys.recorder_token(run)],
            watch=[alive],
            matching=everything,
        )
    if name.startswith("viewer"):
        return _grants(name, sub=[everything], watch=[alive])
    if name.startswith("bridge"):
        pose = f"{keys.PREFIX}/{run}/agent/*/pose"
        cmd_vel = f"{keys.PREFIX}/{run}/agent/*/cmd_vel"
        return _grants(
            name,
            put=[pose],
            sub=[cmd_vel, keys.world_run(run)],
            watch=[alive],
            matching=everything,
        )
    return []


def subjects_of(n_agents: int, tools: tuple[str, ...] = ("viewer", "bridge")) -> list[str]:
    """The node names the world grants something to."""
    return ["recorder", *(f"agent-{i}" for i in range(n_agents)), *tools]


def access_control(run: str, n_agents: int, auth: str = "mtls") -> dict[str, Any]:
    """The world's ``access_control`` section for a run of ``n_agents`` (default deny)."""
    if auth not in AUTHS:
        raise SecurityError(f"auth must be one of {list(AUTHS)}, got {auth!r}")
    by = "cert_common_names" if auth == "mtls" else "usernames"
    rules, subjects, policies = [], [], []
    for name in subjects_of(n_agents):
        grants = role_grants(run, name, n_agents)
        if not grants:
            continue
        rules.extend(grants)
        subjects.append({"id": name, by: [name]})
        policies.append({"id": name, "rules": [r["id"] for r in grants], "subjects": [name]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


# -- a node's whole configuration -----------------------------------------------------


def tls_section(folder: str | Path, name: str, *, listening: bool) -> dict[str, Any]:
    """``transport/link/tls``: the CA, the node's certificate and key, mutual TLS."""
    files = node_files(folder, name)
    section: dict[str, Any] = {
        "root_ca_certificate": str(ca_file(folder)),
        "enable_mtls": True,
        "connect_private_key": str(files.key),
        "connect_certificate": str(files.cert),
        "verify_name_on_connect": True,
    }
    if listening:
        section["listen_private_key"] = str(files.key)
        section["listen_certificate"] = str(files.cert)
    return section


def usrpwd_section(
    folder: str | Path, name: str, password: str, *, listening: bool
) -> dict[str, Any]:
    """``transport/auth/usrpwd``: the node's user and password; the listener's dictionary."""
    section: dict[str, Any] = {"user": name, "password": password}
    if listening:
        section["dictionary_file"] = str(dictionary_file(folder))
    return section


def node_config(
    folder: str | Path,
    name: str,
    run: str,
    n_agents: int,
    *,
    auth: str = "mtls",
    password: str | None = None,
) -> dict[str, Any]:
    """The Zenoh configuration of node ``name`` (``world``: listening, access control;
    ``replay``: listening, its own bus).

    ``password``: the node's usrpwd password (read from its ``password`` file by the
    caller); needed for ``auth="usrpwd"`` only."""
    if auth not in AUTHS:
        raise SecurityError(f"auth must be one of {list(AUTHS)}, got {auth!r}")
    # the world is the hub; the replay tool listens too (its own bus, no access control)
    listening = name == "world" or name.startswith("replay")
    transport: dict[str, Any] = {}
    if auth == "mtls":
        transport["link"] = {"tls": tls_section(folder, name, listening=listening)}
    else:
        if not password:
            raise SecurityError(f"usrpwd needs {name}'s password")
        transport["auth"] = {"usrpwd": usrpwd_section(folder, name, password, listening=listening)}
    config: dict[str, Any] = {"transport": transport}
    if name == "world":
        config["access_control"] = access_control(run, n_agents, auth)
    return config


def protocol(auth: str) -> str:
    """The endpoint protocol of a profile's links: ``tls`` for mtls, ``tcp`` for usrpwd."""
    return "tls" if auth == "mtls" else "tcp"


def with_protocol(endpoint: str, auth: str) -> str:
    """``endpoint`` with its protocol set to the profile's (``tcp/h:p`` -> ``tls/h:p``)."""
    proto, sep, rest = endpoint.partition("/")
    if not sep or proto not in ("tcp", "tls"):
        raise SecurityError(f"the secure profile runs on tcp/ or tls/ endpoints, got {endpoint!r}")
    return f"{protocol(auth)}/{rest}"


def encode(config: dict[str, Any]) -> str:
    """A node configuration as the text of its JSON5 file (JSON is JSON5)."""
    return json.dumps(config, indent=1) + "\n"
