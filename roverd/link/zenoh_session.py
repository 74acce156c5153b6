"""The rover's Zenoh session settings, and the start-up checks of its security section.

Endpoints, scouting, lease and the transport's limits (message size, batches,
sessions, handshake timeouts; shared memory off) from ``[zenoh]``; mutual TLS
or user/password and the access list (:mod:`roverd.link.zenoh_access`) from
``[security]``, whose files and their folders are checked first. Every refusal
names the config key at fault.
"""

from __future__ import annotations

import datetime
import json
import stat
from pathlib import Path

import zenoh
from cryptography import x509

from roverd.config import SecurityConfig, ZenohConfig
from roverd.errors import ConfigError
from roverd.link.zenoh_access import access_control

# Zenoh's default is 1 GiB: a 300 MB query raised the rover's RSS by 285 MB. A path
# upload is at most roverd.commands.MAX_PATH_BYTES; anything bigger is refused unread.
# The stations' limit (roverd.tools.ground); the rover's own is [zenoh] max_message_bytes.
MAX_MESSAGE_BYTES = 256 * 1024
PRIORITIES = (
    "control",
    "real_time",
    "interactive_high",
    "interactive_low",
    "data_high",
    "data",
    "data_low",
    "background",
)


def listen_endpoint(endpoint: str, cfg: ZenohConfig) -> str:
    """A ``tls/`` listener with its TLS handshake timeout (Zenoh's default: 10 s); others as
    they are. The timeout is an endpoint setting, after ``#``."""
    if not endpoint.startswith("tls/") or "tls_handshake_timeout_ms" in endpoint:
        return endpoint
    joiner = ";" if "#" in endpoint else "#"
    return f"{endpoint}{joiner}tls_handshake_timeout_ms={round(cfg.tls_handshake_timeout_s * 1000)}"


def transport_limits(cfg: ZenohConfig) -> dict[str, object]:
    """Zenoh's settings for what a session may cost, from ``[zenoh]`` (each documented in
    docs/security-guide.md)."""
    return {
        # a peer on the same host gets a 16 MiB shared-memory segment mapped into the rover
        # for its large messages, and it stayed mapped after the session closed: 16 MB more
        # resident (and locked) per session of a local attacker. Off: the rover's peers
        # are remote, and a local one only loses a copy it does not need
        "transport/shared_memory/enabled": False,
        "transport/link/rx/max_message_size": cfg.max_message_bytes,
        "transport/link/rx/buffer_size": cfg.batch_bytes,
        "transport/link/tx/batch_size": cfg.batch_bytes,
        "transport/link/tx/queue/size": {p: cfg.queue_batches for p in PRIORITIES},
        "transport/unicast/max_sessions": cfg.max_sessions,
        "transport/unicast/accept_pending": cfg.accept_pending,
        "transport/unicast/accept_timeout": round(cfg.accept_timeout_s * 1000),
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


def _require_safe_folders(key: str, path: str) -> None:
    """A file is only as safe as its folders: in one that group or others may write, they can
    rename the file away and put their own key (or CA) in its place, whatever the file's
    own mode. The file's folder and every folder above it must be writable by the owner
    only; a folder above with the sticky bit (``/tmp``) is allowed, since there nobody may
    rename what they do not own, but never the file's own folder."""
    folder = Path(path).resolve().parent
    for level, directory in enumerate([folder, *folder.parents]):
        mode = directory.stat().st_mode
        writable = mode & (stat.S_IWGRP | stat.S_IWOTH)
        if writable and (level == 0 or not mode & stat.S_ISVTX):
            raise ConfigError(
                f"security.{key}: {path}: the folder {directory} is writable by group or "
                f"others (mode {stat.S_IMODE(mode):04o}), so they could replace the file: "
                f"chmod go-w {directory}"
            )


def _load_certificate(key: str, path: str) -> x509.Certificate:
    try:
        return x509.load_pem_x509_certificate(Path(path).read_bytes())
    except ValueError as err:
        raise ConfigError(f"security.{key}: {path}: not a PEM certificate: {err}") from err


def certificate_not_after(path: str, key: str = "certificate") -> datetime.datetime:
    """When the certificate at ``path`` expires (UTC); a ConfigError names ``key``.

    The rover and the stations leave the network at their own certificate's
    ``notAfter`` rather than trust Zenoh's ``close_link_on_expiration`` alone: in
    Zenoh 1.10.2 a link that reconnects within the expiry second (the handshake
    checks whole seconds) can outlive the certificate for good (docs/security-guide.md).
    """
    return _load_certificate(key, path).not_valid_after_utc


def _require_current_certificate(key: str, path: str) -> None:
    cert = _load_certificate(key, path)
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
            _require_safe_folders(key, getattr(security, key))
        _require_private("private_key", security.private_key)
        _require_current_certificate("certificate", security.certificate)
    else:
        for key in ("password_file", "credentials_file"):
            _require_file(key, getattr(security, key))
            _require_safe_folders(key, getattr(security, key))
            _require_private(key, getattr(security, key))
    if not security.active_operators:
        revoked = " (all revoked)" if security.operators else ""
        raise ConfigError(f"security.operators: empty{revoked}: nobody could drive this rover")


def session_config(
    cfg: ZenohConfig, security: SecurityConfig | None = None, rover: str = ""
) -> zenoh.Config:
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(cfg.mode))
    listen = [listen_endpoint(e, cfg) for e in cfg.listen]
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(cfg.connect))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(cfg.multicast_scouting))
    conf.insert_json5("transport/link/tx/lease", json.dumps(round(cfg.lease_s * 1000)))
    for path, value in transport_limits(cfg).items():
        conf.insert_json5(path, json.dumps(value))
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
