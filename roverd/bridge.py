"""The rover's Zenoh session: key space ``rover/<name>/...``; callbacks never touch state.

- ``rover/<name>/cmd``: queryable; queries wait in a bounded FIFO that the loop
  drains once per tick and answers from there, on the rover's own key;
- ``rover/<name>/telemetry`` and ``.../status``: publishers with congestion
  control DROP (a frozen receiver never blocks the loop);
- ``rover/<name>/alive``: the rover's liveliness token;
- ``station/*/alive``: ground stations' tokens, watched with history.
"""

from __future__ import annotations

import contextlib
import datetime
import json
from pathlib import Path
from typing import Any

import zenoh
from cryptography import x509

from roverd.config import SecurityConfig, ZenohConfig
from roverd.errors import ConfigError
from roverd.ports import Incoming

QUERY_QUEUE = 256
PRESENCE_QUEUE = 64


def access_control(rover: str, security: SecurityConfig) -> dict[str, Any]:
    """Default deny; operators command and read; observers only read."""
    prefix = f"rover/{rover}"
    rules = [
        {
            "id": "command",
            "messages": ["query", "reply", "declare_queryable"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": [f"{prefix}/cmd"],
        },
        {
            "id": "read",
            "messages": ["put", "declare_subscriber"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": [f"{prefix}/telemetry", f"{prefix}/status"],
        },
        {
            "id": "see-rover",
            "messages": ["liveliness_token", "liveliness_query", "declare_liveliness_subscriber"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": [f"{prefix}/alive"],
        },
        # only an operator's presence keeps a driving rover from its station-lost failsafe
        {
            "id": "be-station",
            "messages": ["liveliness_token", "declare_liveliness_subscriber", "liveliness_query"],
            "flows": ["ingress", "egress"],
            "permission": "allow",
            "key_exprs": ["station/*/alive"],
        },
    ]
    field = "cert_common_names" if security.mode == "mtls" else "usernames"
    subjects, policies = [], []
    if security.active_operators:
        subjects.append({"id": "operators", field: list(security.active_operators)})
        policies.append(
            {
                "id": "operators",
                "subjects": ["operators"],
                "rules": ["command", "read", "see-rover", "be-station"],
            }
        )
    if security.active_observers:
        subjects.append({"id": "observers", field: list(security.active_observers)})
        policies.append(
            {"id": "observers", "subjects": ["observers"], "rules": ["read", "see-rover"]}
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def _require_file(key: str, path: str) -> str:
    if not Path(path).is_file():
        raise ConfigError(f"security.{key}: {path}: no such file")
    return path


def _require_private(key: str, path: str) -> None:
    """A secret readable (or writable) by group or others is refused, not fixed behind the
    operator's back: the key may already have leaked."""
    mode = Path(path).stat().st_mode & 0o777
    if mode & 0o077:
        raise ConfigError(
            f"security.{key}: {path} is accessible by group or others (mode {mode:04o}): "
            f"chmod 600 {path} (and consider it leaked if others could read it)"
        )


def _require_current_certificate(key: str, path: str) -> None:
    try:
        cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
    except ValueError as err:
        raise ConfigError(f"security.{key}: {path}: not a PEM certificate: {err}") from err
    now = datetime.datetime.now(datetime.UTC)
    if not cert.not_valid_before_utc <= now <= cert.not_valid_after_utc:
        raise ConfigError(
            f"security.{key}: {path} is valid from {cert.not_valid_before_utc:%Y-%m-%d %H:%M} "
            f"to {cert.not_valid_after_utc:%Y-%m-%d %H:%M} UTC, not now: renew it "
            "(roverctl certs DIR --rover NAME ...)"
        )


def check_security(cfg: ZenohConfig, security: SecurityConfig) -> None:
    """Start-up checks that name the config key at fault."""
    if security.mode == "none":
        return
    if security.mode == "mtls":
        plain = [e for e in cfg.listen + cfg.connect if not e.startswith("tls/")]
        if plain:
            raise ConfigError(
                f"zenoh.listen/connect: {plain} with security.mode = mtls: "
                "use tls/HOST:PORT endpoints"
            )
        for key in ("ca_certificate", "certificate", "private_key"):
            _require_file(key, getattr(security, key))
        _require_private("private_key", security.private_key)
        _require_current_certificate("certificate", security.certificate)
    else:
        for key in ("password_file", "credentials_file"):
            _require_file(key, getattr(security, key))
            _require_private(key, getattr(security, key))
    if not security.active_operators:
        revoked = " (all revoked)" if security.operators else ""
        raise ConfigError(f"security.operators: empty{revoked}: nobody could drive this rover")


def session_config(
    cfg: ZenohConfig, security: SecurityConfig | None = None, rover: str = ""
) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    conf.insert_json5("listen/endpoints", json.dumps(cfg.listen))
    conf.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("transport/link/tx/lease", json.dumps(round(cfg.lease_s * 1000)))
    if security is not None and security.mode != "none":
        check_security(cfg, security)
        if security.mode == "mtls":
            conf.insert_json5(
                "transport/link/tls",
                json.dumps(
                    {
                        "root_ca_certificate": security.ca_certificate,
                        "listen_private_key": security.private_key,
                        "listen_certificate": security.certificate,
                        "connect_private_key": security.private_key,
                        "connect_certificate": security.certificate,
                        "enable_mtls": True,
                        "verify_name_on_connect": False,
                        # a peer whose certificate expires mid-session is cut off then,
                        # not at its next connect (measured: closed within 1 s of expiry)
                        "close_link_on_expiration": True,
                    }
                ),
            )
        else:
            password = Path(security.password_file).read_text().strip()
            conf.insert_json5(
                "transport/auth/usrpwd",
                json.dumps(
                    {
                        "user": security.user,
                        "password": password,
                        "dictionary_file": security.credentials_file,
                    }
                ),
            )
        conf.insert_json5("access_control", json.dumps(access_control(rover, security)))
    for path, value in cfg.json5.items():
        conf.insert_json5(path, json.dumps(value))
    return conf


def station_from_key(key: str) -> str:
    parts = key.split("/")
    return parts[1] if len(parts) >= 3 else key


class ZenohLink:
    """Implements :class:`roverd.ports.GroundLink` on a Zenoh session."""

    def __init__(
        self, rover_name: str, cfg: ZenohConfig, security: SecurityConfig | None = None
    ) -> None:
        self.prefix = f"rover/{rover_name}"
        self.session = zenoh.open(session_config(cfg, security, rover_name))
        try:
            self._cmd_key = f"{self.prefix}/cmd"
            self._queryable = self.session.declare_queryable(
                self._cmd_key, zenoh.handlers.FifoChannel(QUERY_QUEUE)
            )
            drop = zenoh.CongestionControl.DROP
            self._telemetry = self.session.declare_publisher(
                f"{self.prefix}/telemetry", congestion_control=drop, express=True
            )
            self._status = self.session.declare_publisher(
                f"{self.prefix}/status", congestion_control=drop
            )
            self._token = self.session.liveliness().declare_token(f"{self.prefix}/alive")
            self._presence = self.session.liveliness().declare_subscriber(
                "station/*/alive", zenoh.handlers.FifoChannel(PRESENCE_QUEUE), history=True
            )
        except Exception:
            self.session.close()
            raise
        self.publish_errors = 0

    def poll_commands(self, limit: int) -> list[Incoming]:
        out: list[Incoming] = []
        while len(out) < limit:
            query = self._queryable.try_recv()
            if query is None:
                break
            payload = query.payload.to_bytes() if query.payload is not None else b""
            out.append(Incoming(payload, self._replier(query)))
        return out

    def _replier(self, query: Any) -> Any:
        key = self._cmd_key

        def reply(data: bytes) -> None:
            try:
                query.reply(key, data)
            except zenoh.ZError:
                self.publish_errors += 1
            finally:
                with contextlib.suppress(zenoh.ZError):
                    query.drop()

        return reply

    def poll_presence(self) -> list[tuple[str, bool]]:
        events = []
        while (sample := self._presence.try_recv()) is not None:
            alive = sample.kind == zenoh.SampleKind.PUT
            events.append((station_from_key(str(sample.key_expr)), alive))
        return events

    def publish_telemetry(self, payload: bytes) -> None:
        self._put(self._telemetry, payload)

    def publish_status(self, payload: bytes) -> None:
        self._put(self._status, payload)

    def _put(self, publisher: Any, payload: bytes) -> None:
        try:
            publisher.put(payload)
        except zenoh.ZError:
            self.publish_errors += 1

    def close(self) -> None:
        for entity in (self._presence, self._queryable, self._telemetry, self._status, self._token):
            with contextlib.suppress(Exception):
                entity.undeclare()
        self.session.close()
