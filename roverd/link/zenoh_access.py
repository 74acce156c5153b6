"""Who may do what on the rover's Zenoh key space: the keys and the access list (pure data).

The access list binds each key to the authenticated name: a station's
certificate common name (or user name) may query only its own ``cmd`` key,
put only on its own ``estop`` key and declare only its own ``alive`` token;
only the rover publishes telemetry and status, declares the queryables and
the rover's token. Through a Zenoh router the same per-station list is the
router's (it alone sees each station's certificate): :func:`router_access_control`.
No Zenoh import: the list is a plain dict that the session (or a router's
config) takes as its ``access_control`` section.
"""

from __future__ import annotations

import re
from typing import Any

from roverd.config import SecurityConfig
from roverd.messages import STATION_NAME

_STATION = re.compile(STATION_NAME)


def cmd_key(rover: str, station: str) -> str:
    return f"rover/{rover}/cmd/{station}"


def estop_key(rover: str, station: str) -> str:
    return f"rover/{rover}/estop/{station}"


def alive_key(station: str) -> str:
    return f"station/{station}/alive"


def _rule(rule_id: str, messages: list[str], flow: str, keys: list[str]) -> dict[str, Any]:
    return {
        "id": rule_id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": keys,
    }


def station_rules(rover: str, station: str, operator: bool) -> list[dict[str, Any]]:
    """What the session facing ``station`` lets it do (ingress: from it; egress: to it).

    ``station`` may be ``*`` for a router that carries every station's traffic.
    """
    p = f"rover/{rover}"
    tag = "any" if station == "*" else station
    rules = [
        _rule(f"{tag}-read", ["put"], "egress", [f"{p}/telemetry", f"{p}/status"]),
        # the fleet's subscriptions too (roverctl list, the console: rover/*/status): a
        # declaration is allowed only on a key expression a rule's includes, and this
        # rover publishes only its own telemetry and status (egress above) whatever the
        # wildcard matches
        _rule(
            f"{tag}-subscribe",
            ["declare_subscriber"],
            "ingress",
            [f"{p}/telemetry", f"{p}/status", "rover/*/telemetry", "rover/*/status"],
        ),
        _rule(f"{tag}-see-rover", ["liveliness_token"], "egress", [f"{p}/alive"]),
        # discovery: a station lists the rovers with a liveliness query on rover/*/alive
        _rule(
            f"{tag}-discover",
            ["liveliness_query", "declare_liveliness_subscriber"],
            "ingress",
            ["rover/*/alive"],
        ),
    ]
    if operator:
        rules += [
            _rule(f"{tag}-cmd", ["query"], "ingress", [cmd_key(rover, station)]),
            _rule(f"{tag}-reply", ["reply"], "egress", [cmd_key(rover, station)]),
            _rule(f"{tag}-cmd-route", ["declare_queryable"], "egress", [cmd_key(rover, station)]),
            _rule(f"{tag}-estop", ["put"], "ingress", [estop_key(rover, station)]),
            _rule(f"{tag}-estop-route", ["declare_subscriber"], "egress", [f"{p}/estop/*"]),
            _rule(f"{tag}-token", ["liveliness_token"], "ingress", [alive_key(station)]),
            _rule(
                f"{tag}-watch",
                ["declare_liveliness_subscriber", "liveliness_query"],
                "egress",
                ["station/*/alive"],
            ),
        ]
    return rules


def _mirrored(rules: list[dict[str, Any]], suffix: str) -> list[dict[str, Any]]:
    """The same rules seen from the other end of the link (a router facing the rover)."""
    swap = {"ingress": "egress", "egress": "ingress"}
    return [
        {**r, "id": f"{r['id']}-{suffix}", "flows": [swap[f] for f in r["flows"]]} for r in rules
    ]


def _acl(
    security: SecurityConfig, parties: list[tuple[str, str, list[dict[str, Any]]]]
) -> dict[str, Any]:
    field = "cert_common_names" if security.mode == "mtls" else "usernames"
    rules: list[dict[str, Any]] = []
    subjects, policies = [], []
    for subject_id, name, own in parties:
        rules += own
        subjects.append({"id": subject_id, field: [name]})
        policies.append(
            {"id": subject_id, "subjects": [subject_id], "rules": [r["id"] for r in own]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _station_parties(rover: str, security: SecurityConfig) -> list[tuple[str, str, list[Any]]]:
    # revoked names never enter the list (security.revoked)
    parties = [(f"op-{s}", s, station_rules(rover, s, True)) for s in security.active_operators]
    parties += [(f"obs-{s}", s, station_rules(rover, s, False)) for s in security.active_observers]
    return parties


def access_control(rover: str, security: SecurityConfig) -> dict[str, Any]:
    """The rover's own list: default deny; each station its own keys; routers carry them all."""
    parties = _station_parties(rover, security)
    for router in security.routers:
        # a router vouches for the stations behind it: its own list enforces their keys
        parties.append((f"router-{router}", router, station_rules(rover, "*", True)))
    return _acl(security, parties)


def rover_identity(rover: str, security: SecurityConfig) -> str:
    """The name the rover's session authenticates with (certificate CN, or user name)."""
    return rover if security.mode == "mtls" else security.user


def router_access_control(rover: str, security: SecurityConfig) -> dict[str, Any]:
    """The list a Zenoh router between the stations and the rover must enforce.

    Each station gets exactly the rules the rover would give it peer to peer;
    the rover's own session gets their mirror image (it publishes, declares the
    queryables, receives the queries and ESTOP puts of every station).
    """
    parties = _station_parties(rover, security)
    parties.append(
        ("rover", rover_identity(rover, security), _mirrored(station_rules(rover, "*", True), "rv"))
    )
    return _acl(security, parties)


def station_from_key(key: str) -> str:
    """``station/<name>/alive`` or ``rover/<r>/cmd/<name>`` -> name ("" if not a valid name)."""
    parts = key.split("/")
    name = parts[1] if parts[0] == "station" and len(parts) == 3 else parts[-1]
    return name if _STATION.fullmatch(name) else ""
