"""A small certificate authority for one rover and its ground stations (mutual TLS).

    roverctl certs DIR --rover max1 --station laptop-1 --station laptop-2 [--host 192.0.2.5]
    roverctl certs add-station DIR --station laptop-3     (signs with the CA already in DIR)
    roverctl certs show DIR                               (names, serials, roles, expiry)

writes ``ca.pem`` (and ``ca.key``: keep it off the rover), ``<rover>.pem`` /
``<rover>.key`` for the rover and one pair per ground station. Roles are
kept apart by extended key usage, so one certificate cannot stand in for
the other: the rover's certificate is **serverAuth only** (common name and a
DNS subject alternative name = the rover's name, plus the ``--host`` names
and addresses), a station's is **clientAuth only** (common name = the
station name that the rover's ``[security]`` lists as an operator or an
observer). A station that checks the rover's name (``verify_name_on_connect``)
and a TLS stack that checks key usage (rustls does) refuse a station's
certificate posing as the rover.

Validity: the CA lasts ``--ca-days`` (10 years by default), leaves ``--days``
(90 by default): a lost laptop's certificate dies on its own soon. An
existing CA in DIR is reused, never replaced: re-running ``certs`` or
``add-station`` keeps every certificate already issued valid.

Private keys are created 0600 atomically: ``os.open`` with ``O_CREAT |
O_EXCL`` and mode 0600 on a temporary name in the same folder, written,
flushed to disk, then renamed over the target. At no moment does a key exist
with wider permissions (the umask can only narrow them). Keys are EC P-256.
"""

from __future__ import annotations

import contextlib
import datetime
import ipaddress
import os
import secrets
from pathlib import Path
from typing import Literal

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

CA_DAYS = 3650
LEAF_DAYS = 90
SECRET_MODE = 0o600
PUBLIC_MODE = 0o644

Role = Literal["rover", "station"]
CA = tuple[x509.Certificate, ec.EllipticCurvePrivateKey]


class CertError(Exception):
    """The CA is missing or unreadable, or a validity is not positive."""


def _key() -> ec.EllipticCurvePrivateKey:
    return ec.generate_private_key(ec.SECP256R1())


def write_atomic(path: Path, data: bytes, mode: int) -> None:
    """Create ``path`` with exactly ``mode`` (never wider) and replace it in one rename."""
    tmp = path.with_name(f".{path.name}.{secrets.token_hex(6)}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, mode)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def write_secret(path: Path, data: bytes) -> None:
    """A private key or a password file: 0600 from its first byte."""
    write_atomic(path, data, SECRET_MODE)


def _key_bytes(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM,
        serialization.PrivateFormat.PKCS8,
        serialization.NoEncryption(),
    )


def _cert_bytes(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def _name(common_name: str) -> x509.Name:
    return x509.Name(
        [
            x509.NameAttribute(NameOID.COMMON_NAME, common_name),
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, "roverd"),
        ]
    )


def _key_usage(*, signs_certificates: bool) -> x509.KeyUsage:
    """Signatures only; the CA also signs certificates and revocation lists."""
    return x509.KeyUsage(
        digital_signature=True,
        key_cert_sign=signs_certificates,
        crl_sign=signs_certificates,
        content_commitment=False,
        key_encipherment=False,
        data_encipherment=False,
        key_agreement=False,
        encipher_only=False,
        decipher_only=False,
    )


def _validity(
    builder: x509.CertificateBuilder, days: float, now: datetime.datetime | None
) -> x509.CertificateBuilder:
    if days <= 0:
        raise CertError(f"validity {days} days: must be positive")
    start = now or datetime.datetime.now(datetime.UTC)
    return builder.not_valid_before(start - datetime.timedelta(minutes=5)).not_valid_after(
        start + datetime.timedelta(days=days)
    )


def _ensure_directory(directory: Path) -> None:
    directory.mkdir(mode=0o700, parents=True, exist_ok=True)


def make_ca(directory: Path, days: float = CA_DAYS) -> CA:
    key = _key()
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name("roverd CA"))
        .issuer_name(_name("roverd CA"))
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
    )
    cert = (
        _validity(builder, days, None)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(_key_usage(signs_certificates=True), critical=True)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(key.public_key()), critical=False)
        .sign(key, hashes.SHA256())
    )
    _ensure_directory(directory)
    write_secret(directory / "ca.key", _key_bytes(key))
    write_atomic(directory / "ca.pem", _cert_bytes(cert), PUBLIC_MODE)
    return cert, key


def load_ca(directory: Path) -> CA:
    """The CA already in ``directory``: what ``add-station`` signs with."""
    try:
        cert = x509.load_pem_x509_certificate((directory / "ca.pem").read_bytes())
        key = serialization.load_pem_private_key((directory / "ca.key").read_bytes(), None)
    except FileNotFoundError as err:
        raise CertError(
            f"{directory}: no CA here ({err.filename} missing): "
            f"make one with roverctl certs {directory} --rover NAME --station NAME"
        ) from err
    except ValueError as err:
        raise CertError(f"{directory}: the CA files cannot be read: {err}") from err
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertError(f"{directory}/ca.key: not an EC key")
    if cert.public_key() != key.public_key():
        raise CertError(f"{directory}: ca.key does not belong to ca.pem")
    return cert, key


def make_leaf(
    directory: Path,
    common_name: str,
    ca: CA,
    hosts: list[str],
    days: float = LEAF_DAYS,
    *,
    role: Role,
    now: datetime.datetime | None = None,
    also_client: bool = False,
) -> Path:
    """A rover (serverAuth only) or station (clientAuth only) certificate and its key.

    ``also_client``: a rover (or router) that also connects out over mutual TLS, as
    a rover does to a Zenoh router, needs clientAuth as well (docs/security-guide.md).
    """
    ca_cert, ca_key = ca
    key = _key()
    names: list[x509.GeneralName] = [x509.DNSName(common_name)]
    for host in hosts:
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    usage = ExtendedKeyUsageOID.SERVER_AUTH if role == "rover" else ExtendedKeyUsageOID.CLIENT_AUTH
    builder = (
        x509.CertificateBuilder()
        .subject_name(_name(common_name))
        .issuer_name(ca_cert.subject)
        .public_key(key.public_key())
        .serial_number(x509.random_serial_number())
    )
    cert = (
        _validity(builder, days, now)
        .add_extension(x509.SubjectAlternativeName(names), critical=False)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(_key_usage(signs_certificates=False), critical=True)
        .add_extension(
            x509.ExtendedKeyUsage(
                [usage, ExtendedKeyUsageOID.CLIENT_AUTH]
                if also_client and usage != ExtendedKeyUsageOID.CLIENT_AUTH
                else [usage]
            ),
            critical=False,
        )
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()),
            critical=False,
        )
        .sign(ca_key, hashes.SHA256())
    )
    _ensure_directory(directory)
    write_secret(directory / f"{common_name}.key", _key_bytes(key))
    path = directory / f"{common_name}.pem"
    write_atomic(path, _cert_bytes(cert), PUBLIC_MODE)
    return path


def ca_for(directory: Path, ca_days: float) -> CA:
    """The CA in ``directory`` if there is one, else a new one."""
    if (directory / "ca.pem").exists() or (directory / "ca.key").exists():
        return load_ca(directory)
    return make_ca(directory, ca_days)


def make_all(
    directory: Path,
    rover: str,
    stations: list[str],
    hosts: list[str],
    days: float = LEAF_DAYS,
    ca_days: float = CA_DAYS,
) -> list[Path]:
    ca = ca_for(directory, ca_days)
    rover_hosts = ["localhost", "127.0.0.1", *hosts]
    rover_leaf = make_leaf(directory, rover, ca, rover_hosts, days, role="rover")
    written = [directory / "ca.pem", rover_leaf]
    written += [make_leaf(directory, s, ca, [], days, role="station") for s in stations]
    return written


def add_station(directory: Path, station: str, days: float = LEAF_DAYS) -> Path:
    """A station certificate signed by the existing CA (never a new CA); again = renewal."""
    return make_leaf(directory, station, load_ca(directory), [], days, role="station")


def describe(path: Path) -> dict[str, str]:
    """Name, serial (hex), key usage and expiry of a certificate (``roverctl certs show``)."""
    cert = x509.load_pem_x509_certificate(path.read_bytes())
    cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    try:
        eku = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        known = {
            ExtendedKeyUsageOID.SERVER_AUTH: "serverAuth",
            ExtendedKeyUsageOID.CLIENT_AUTH: "clientAuth",
        }
        roles = ",".join(known.get(u, u.dotted_string) for u in eku)
    except x509.ExtensionNotFound:
        roles = "CA" if cert.issuer == cert.subject else "any"
    return {
        "file": path.name,
        "name": str(cn[0].value) if cn else "",
        "serial": f"{cert.serial_number:x}",
        "usage": roles,
        "not_after": cert.not_valid_after_utc.isoformat(),
    }
