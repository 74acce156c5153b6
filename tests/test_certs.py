"""Certificates and secrets: 0600 keys from the first byte, one CA, roles by key usage,
start-up refusal of readable secrets, revocation by name, links cut at expiry."""

from __future__ import annotations

import contextlib
import datetime
import json
import os
import stat
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from roverd.config import SecurityConfig, ZenohConfig
from roverd.errors import ConfigError
from roverd.link.zenoh_access import access_control
from roverd.link.zenoh_session import check_security
from roverd.tools.certs import (
    CA_DAYS,
    LEAF_DAYS,
    CertError,
    add_station,
    load_ca,
    make_all,
    make_leaf,
    write_secret,
)
from roverd.tools.demo import free_port
from roverd.tools.ground import GroundError, GroundStation, client_config
from roverd.tools.roverctl import main as roverctl
from tools.dev.security_rig import mtls_security

from .test_security import (
    cannot_command,
    start_daemon,
    station,
    tls_creds,
    wait_healthy,
)


def _cert(path: Path) -> x509.Certificate:
    return x509.load_pem_x509_certificate(path.read_bytes())


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def open_umask() -> Iterator[None]:
    """The worst case: a umask that narrows nothing."""
    old = os.umask(0)
    try:
        yield
    finally:
        os.umask(old)


def test_keys_are_0600_even_with_an_open_umask(tmp_path: Path, open_umask: None) -> None:
    make_all(tmp_path, "max1", ["laptop-1"], [])
    for key in ("ca.key", "max1.key", "laptop-1.key"):
        assert _mode(tmp_path / key) == 0o600, key
    assert _mode(tmp_path / "ca.pem") == 0o644
    assert _mode(tmp_path) == 0o700
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary left behind


def test_secrets_are_created_0600_exclusively_and_never_chmodded(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    opened: list[tuple[str, int, int]] = []
    real_open = os.open

    def spy_open(path: Any, flags: int, mode: int = 0o777, **kw: Any) -> int:
        opened.append((str(path), flags, mode))
        return real_open(path, flags, mode, **kw)

    def no_chmod(*args: Any, **kw: Any) -> None:
        raise AssertionError("write-then-chmod leaves a window with the wrong mode")

    monkeypatch.setattr(os, "open", spy_open)
    monkeypatch.setattr(os, "chmod", no_chmod)
    monkeypatch.setattr(Path, "chmod", no_chmod)
    make_all(tmp_path, "max1", ["laptop-1"], [])
    keys = [(p, f, m) for p, f, m in opened if ".key." in p]
    assert len(keys) == 3
    for _path, flags, mode in keys:
        assert flags & os.O_CREAT and flags & os.O_EXCL
        assert mode == 0o600


def test_a_planted_symlink_is_not_followed(tmp_path: Path) -> None:
    """The temporary name is random and opened O_EXCL|O_NOFOLLOW; the rename replaces a
    symlink at the target instead of writing through it."""
    victim = tmp_path / "victim"
    victim.write_text("untouched")
    (tmp_path / "pw").symlink_to(victim)
    write_secret(tmp_path / "pw", b"secret")
    assert victim.read_text() == "untouched"
    assert not (tmp_path / "pw").is_symlink() and _mode(tmp_path / "pw") == 0o600


def test_add_station_signs_with_the_existing_ca(tmp_path: Path) -> None:
    make_all(tmp_path, "max1", ["laptop-1"], [])
    ca_before = (tmp_path / "ca.pem").read_bytes()
    assert roverctl(["certs", "add-station", str(tmp_path), "--station", "laptop-3"]) == 0
    assert (tmp_path / "ca.pem").read_bytes() == ca_before
    ca = _cert(tmp_path / "ca.pem")
    for name in ("laptop-1", "laptop-3", "max1"):
        _cert(tmp_path / f"{name}.pem").verify_directly_issued_by(ca)
    # running the whole set again keeps the CA too
    make_all(tmp_path, "max1", ["laptop-2"], [])
    assert (tmp_path / "ca.pem").read_bytes() == ca_before


def test_add_station_without_a_ca_is_refused(tmp_path: Path) -> None:
    with pytest.raises(CertError, match="no CA here"):
        add_station(tmp_path, "laptop-3")
    assert not (tmp_path / "ca.pem").exists()
    assert roverctl(["certs", "add-station", str(tmp_path), "--station", "x"]) == 1


def test_roles_by_extended_key_usage_and_the_rover_name(tmp_path: Path) -> None:
    make_all(tmp_path, "max1", ["laptop-1"], ["192.0.2.5", "max1.local"])
    rover, laptop = _cert(tmp_path / "max1.pem"), _cert(tmp_path / "laptop-1.pem")
    eku = x509.ExtendedKeyUsage
    assert list(rover.extensions.get_extension_for_class(eku).value) == [
        ExtendedKeyUsageOID.SERVER_AUTH
    ]
    assert list(laptop.extensions.get_extension_for_class(eku).value) == [
        ExtendedKeyUsageOID.CLIENT_AUTH
    ]
    san = rover.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert "max1" in san.get_values_for_type(x509.DNSName)
    assert rover.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == "max1"
    assert "max1.local" in san.get_values_for_type(x509.DNSName)


def test_ca_long_leaves_short_and_configurable(tmp_path: Path) -> None:
    make_all(tmp_path / "a", "max1", ["laptop-1"], [])
    ca, leaf = _cert(tmp_path / "a/ca.pem"), _cert(tmp_path / "a/laptop-1.pem")

    def days(c: x509.Certificate) -> float:
        return (c.not_valid_after_utc - c.not_valid_before_utc).total_seconds() / 86400

    assert days(ca) == pytest.approx(CA_DAYS, abs=0.01)
    assert days(leaf) == pytest.approx(LEAF_DAYS, abs=0.01)
    assert LEAF_DAYS * 10 < CA_DAYS
    b = str(tmp_path / "b")
    args = ["certs", b, "--rover", "r", "--station", "s", "--days", "7", "--ca-days", "400"]
    assert roverctl(args) == 0
    assert days(_cert(tmp_path / "b/s.pem")) == pytest.approx(7, abs=0.01)
    assert days(_cert(tmp_path / "b/ca.pem")) == pytest.approx(400, abs=0.01)


def _mtls(tmp_path: Path, **overrides: Any) -> SecurityConfig:
    return SecurityConfig(
        mode="mtls",
        ca_certificate=str(tmp_path / "ca.pem"),
        certificate=str(tmp_path / "max1.pem"),
        private_key=str(tmp_path / "max1.key"),
        operators=["laptop-1"],
        **overrides,
    )


ZENOH = ZenohConfig(listen=["tls/127.0.0.1:7447"])


@pytest.mark.parametrize("mode", [0o640, 0o604, 0o660, 0o644])
def test_daemon_refuses_a_readable_private_key(tmp_path: Path, mode: int) -> None:
    make_all(tmp_path, "max1", ["laptop-1"], [])
    check_security(ZENOH, _mtls(tmp_path))  # 0600: fine
    (tmp_path / "max1.key").chmod(mode)
    with pytest.raises(ConfigError, match=r"security\.private_key: .*group or others"):
        check_security(ZENOH, _mtls(tmp_path))


@pytest.mark.parametrize("key", ["password_file", "credentials_file"])
def test_daemon_refuses_readable_password_files(tmp_path: Path, key: str) -> None:
    files = {"password_file": tmp_path / "pw", "credentials_file": tmp_path / "creds"}
    for path in files.values():
        write_secret(path, b"x:y\n")
    security = SecurityConfig(
        mode="usrpwd", operators=["op"], **{k: str(v) for k, v in files.items()}
    )
    check_security(ZenohConfig(listen=["tcp/127.0.0.1:7447"]), security)
    files[key].chmod(0o644)
    with pytest.raises(ConfigError, match=rf"security\.{key}: .*mode 0644"):
        check_security(ZenohConfig(listen=["tcp/127.0.0.1:7447"]), security)


def test_daemon_refuses_its_own_expired_certificate(tmp_path: Path) -> None:
    make_all(tmp_path, "max1", ["laptop-1"], [])
    long_ago = datetime.datetime.now(datetime.UTC) - datetime.timedelta(days=30)
    make_leaf(tmp_path, "max1", load_ca(tmp_path), [], 1, role="rover", now=long_ago)
    with pytest.raises(ConfigError, match=r"security\.certificate: .*not now"):
        check_security(ZENOH, _mtls(tmp_path))


def test_a_station_with_an_expired_certificate_says_so_before_connecting(tmp_path: Path) -> None:
    make_all(tmp_path, "max1", ["laptop-1"], [])
    long_ago = datetime.datetime.now(datetime.UTC) - datetime.timedelta(days=30)
    make_leaf(tmp_path, "laptop-1", load_ca(tmp_path), [], 1, role="station", now=long_ago)
    config = client_config(["tls/127.0.0.1:1"], credentials=tls_creds(tmp_path, "laptop-1"))
    with pytest.raises(GroundError, match=r"laptop-1\.pem expired at .*add-station"):
        GroundStation("max1", [], "laptop-1", config=config)


def test_revoked_names_never_enter_the_access_list(tmp_path: Path) -> None:
    security = _mtls(
        tmp_path, observers=["laptop-2", "laptop-9"], revoked=["laptop-1", "laptop-9"]
    ).model_copy(update={"operators": ["laptop-1", "laptop-3"]})
    acl = json.dumps(access_control("max1", security))
    assert "laptop-3" in acl and "laptop-2" in acl
    assert "laptop-1" not in acl and "laptop-9" not in acl
    everyone_revoked = _mtls(tmp_path, revoked=["laptop-1"])
    make_all(tmp_path, "max1", ["laptop-1"], [])
    with pytest.raises(ConfigError, match=r"security\.operators: empty \(all revoked\)"):
        check_security(ZENOH, everyone_revoked)


# -- against Zenoh itself ---------------------------------------------------------------


def _peer(directory: Path, name: str, listen: list[str], connect: list[str]) -> zenoh.Session:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("listen/endpoints", json.dumps(listen))
    conf.insert_json5("connect/endpoints", json.dumps(connect))
    conf.insert_json5("scouting/multicast/enabled", "false")
    tls = {
        "root_ca_certificate": str(directory / "ca.pem"),
        "enable_mtls": True,
        "verify_name_on_connect": False,
        "listen_certificate": str(directory / f"{name}.pem"),
        "listen_private_key": str(directory / f"{name}.key"),
        "connect_certificate": str(directory / f"{name}.pem"),
        "connect_private_key": str(directory / f"{name}.key"),
    }
    conf.insert_json5("transport/link/tls", json.dumps(tls))
    return zenoh.open(conf)


def _connects(directory: Path, server: str, client: str) -> bool:
    endpoint = f"tls/127.0.0.1:{free_port()}"
    listener = _peer(directory, server, [endpoint], [])
    try:
        dialer = _peer(directory, client, [], [endpoint])
        try:
            end = time.monotonic() + 3.0
            while time.monotonic() < end:
                if list(listener.info.peers_zid()):
                    return True
                time.sleep(0.1)
            return False
        finally:
            dialer.close()
    finally:
        listener.close()


@pytest.mark.slow
def test_zenoh_on_the_station_closes_the_link_at_the_rover_certificates_expiry(
    tmp_path: Path,
) -> None:
    """The station side of close_link_on_expiration (tools/ground.py's client config),
    against a bare peer that does not close on expiry itself.

    Only the first link's close is asserted. The station reconnects at once, and rustls
    checks validity in whole seconds, so a reconnect inside the expiry second is
    accepted; its link's expiry is already due and races its construction in Zenoh
    1.10.2 (the task cannot reach the link yet and gives up), so that link may stay up
    for good: seen in 2 full-suite runs of many, never alone. That is why the rover and
    the stations also leave at their own certificate's expiry (the tests below), and why
    the link is watched here as the rover's liveliness token (its DELETE is the first
    link's close even when a reconnect follows within milliseconds).
    """
    make_all(tmp_path, "max1", ["laptop-1"], [])
    # long enough to connect on a loaded machine; the link must end at expiry, not before
    days = 20 / 86400
    make_leaf(tmp_path, "max1", load_ca(tmp_path), ["localhost", "127.0.0.1"], days, role="rover")
    endpoint = f"tls/127.0.0.1:{free_port()}"
    rover = _peer(tmp_path, "max1", [endpoint], [])
    try:
        token = rover.liveliness().declare_token("rover/max1/alive")
        laptop = zenoh.open(client_config([endpoint], credentials=tls_creds(tmp_path, "laptop-1")))
        try:
            expires = _cert(tmp_path / "max1.pem").not_valid_after_utc.timestamp()
            changes = laptop.liveliness().declare_subscriber(
                "rover/max1/alive", zenoh.handlers.FifoChannel(64), history=True
            )
            first = _next_change(changes, time.time() + 10.0)
            assert first is not None and first[1] == zenoh.SampleKind.PUT, "never linked"
            assert time.time() < expires - 2.0, "connected too late to tell"
            change = _next_change(changes, expires + 5.0)
            assert change is not None, "still linked 5 s after the certificate expired"
            at, kind = change
            assert kind == zenoh.SampleKind.DELETE
            assert expires - 1.0 <= at <= expires + 3.0, f"closed {at - expires:+.2f} s from expiry"
        finally:
            laptop.close()
        token.undeclare()
    finally:
        rover.close()


@pytest.mark.slow
def test_a_station_leaves_the_network_at_its_own_certificates_expiry(tmp_path: Path) -> None:
    """GroundStation closes its session at its own certificate's notAfter: here neither side
    has Zenoh's expiry check, so only the station's own doing can end the link."""
    make_all(tmp_path, "max1", ["laptop-0"], [])
    add_station(tmp_path, "laptop-1", days=12 / 86400)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    rover = _peer(tmp_path, "max1", [endpoint], [])
    try:
        config = client_config([endpoint], credentials=tls_creds(tmp_path, "laptop-1"))
        config.insert_json5("transport/link/tls/close_link_on_expiration", "false")
        gs = GroundStation("max1", [], "laptop-1", timeout_s=0.5, config=config)
        try:
            expires = _cert(tmp_path / "laptop-1.pem").not_valid_after_utc.timestamp()
            assert _wait_for(lambda: bool(list(rover.info.peers_zid())), 10.0), "never linked"
            assert time.time() < expires - 2.0, "connected too late to tell"
            with pytest.raises(GroundError, match=r"sent no reply|no such rover"):
                gs.send({"type": "heartbeat"})  # the bare peer answers nothing, but it is up
            down_at = _first_time(lambda: not list(rover.info.peers_zid()), expires + 5.0)
            assert down_at is not None, "the station stayed linked 5 s past its expiry"
            assert down_at >= expires - 1.0, f"left {expires - down_at:.2f} s before expiry"
            with pytest.raises(GroundError, match=r"laptop-1\.pem expired at .* renew it"):
                gs.send({"type": "heartbeat"})
            with pytest.raises(GroundError, match="expired"):
                gs.estop()
        finally:
            gs.close()
            gs.close()  # idempotent after the expiry closed it
    finally:
        rover.close()


@pytest.mark.slow
def test_a_rover_leaves_the_network_at_its_own_certificates_expiry(tmp_path: Path) -> None:
    """roverd at its certificate's notAfter: off the network (its liveliness gone, commands
    unanswered), its stations read as gone (so it holds), the loop still running, the
    reason in its log. The station here has no expiry check of its own: the rover's doing."""
    tls = tmp_path / "tls"
    make_all(tls, "max1", ["laptop-1"], [])
    # the daemon starts and the station connects well within this on a loaded machine
    make_leaf(tls, "max1", load_ca(tls), ["localhost", "127.0.0.1"], 45 / 86400, role="rover")
    expires = _cert(tls / "max1.pem").not_valid_after_utc.timestamp()
    security = mtls_security(tls, ["laptop-1"])
    for port, daemon, rig in start_daemon(tmp_path, security, "tls"):
        config = client_config([f"tls/127.0.0.1:{port}"], credentials=tls_creds(tls, "laptop-1"))
        config.insert_json5("transport/link/tls/close_link_on_expiration", "false")
        gs = GroundStation("max1", [], "laptop-1", timeout_s=1.0, config=config)
        try:
            log = rig.directory / "roverd.log"
            wait_healthy(gs, daemon, log)
            assert gs.take().accepted
            assert gs.send({"type": "arm"}).accepted
            assert gs.send({"type": "mode", "mode": "MANUAL"}).accepted
            assert time.time() < expires - 2.0, "up too late to tell"
            while time.time() < expires - 0.3:  # driving, commanded, until the expiry
                with contextlib.suppress(GroundError):  # a late answer on a loaded machine
                    gs.send({"type": "manual", "throttle": 0.1, "steer": 0.0})
                time.sleep(0.1)
            time.sleep(max(0.0, expires - time.time()) + 3.0)
            assert not gs.rover_alive(1.0)
            with pytest.raises(GroundError):
                gs.send({"type": "heartbeat"})
            assert daemon.poll() is None, "the daemon must keep its loop (holding), not exit"
            events = [json.loads(line) for line in log.read_text().splitlines() if line[:1] == "{"]
            expired = [i for i, e in enumerate(events) if "certificate has expired" in e["event"]]
            assert len(expired) == 1, "the expiry must be logged once"
            after = events[expired[0] :]
            assert any(e["event"] == "ground station gone" for e in after)
            holds = [e for e in after if e["event"] == "mode" and "-> HOLD" in e["transition"]]
            assert holds, "it did not hold after its certificate expired"
        finally:
            gs.close()


def _next_change(changes: Any, until_epoch_s: float) -> tuple[float, zenoh.SampleKind] | None:
    """The next liveliness change and the wall-clock time it was seen (polled every 10 ms)."""
    while time.time() < until_epoch_s:
        sample = changes.try_recv()
        if sample is not None:
            return time.time(), sample.kind
        time.sleep(0.01)
    return None


def _first_time(predicate: Callable[[], bool], until_epoch_s: float) -> float | None:
    """The wall-clock time (epoch seconds) ``predicate`` first held, polled every 50 ms;
    None if it never did before ``until_epoch_s``."""
    while time.time() < until_epoch_s:
        if predicate():
            return time.time()
        time.sleep(0.05)
    return None


def _wait_for(predicate: Callable[[], bool], seconds: float) -> bool:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if predicate():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.slow
def test_a_station_certificate_cannot_pose_as_the_rover(tmp_path: Path) -> None:
    """Zenoh's TLS (rustls) checks the extended key usage: a clientAuth-only station
    certificate is refused as a server, the serverAuth-only rover certificate as a client."""
    make_all(tmp_path, "max1", ["laptop-1", "laptop-2"], [])
    assert _connects(tmp_path, "max1", "laptop-1")  # the real pairing works
    assert not _connects(tmp_path, "laptop-2", "laptop-1")  # an observer posing as the rover
    assert not _connects(tmp_path, "max1", "max1")  # the rover's certificate as a client


@pytest.mark.slow
def test_revoked_and_expiring_stations_against_the_daemon(tmp_path: Path) -> None:
    """A revoked operator with a valid certificate gets nothing; an operator whose
    certificate expires mid-session is off the network when it expires (its station leaves,
    and the rover's close_link_on_expiration closes the link), and says so."""
    tls = tmp_path / "tls"
    make_all(tls, "max1", ["laptop-1", "laptop-3"], [])
    security = mtls_security(tls, ["laptop-1", "laptop-3", "laptop-4"], revoked=["laptop-3"])
    for port, daemon, rig in start_daemon(tmp_path, security, "tls"):
        operator = station(port, "tls", "laptop-1", tls_creds(tls, "laptop-1"))
        revoked = station(port, "tls", "laptop-3", tls_creds(tls, "laptop-3"))
        try:
            wait_healthy(operator, daemon, rig.directory / "roverd.log")
            assert operator.take().accepted
            assert operator.send({"type": "heartbeat"}).accepted
            assert cannot_command(revoked)
            assert revoked.latest("status", 1.5) is None
            # a certificate that expires 6 s from now, issued once the rover is up
            add_station(tls, "laptop-4", days=6.0 / 86400)
            expiring = station(port, "tls", "laptop-4", tls_creds(tls, "laptop-4"))
            expires = _cert(tls / "laptop-4.pem").not_valid_after_utc.timestamp()
            try:
                # an answer (laptop-1 is in control) shows the session works until expiry
                assert expiring.send({"type": "heartbeat"}).reason == "controlled by laptop-1"
                time.sleep(max(0.0, expires - time.time()) + 2.0)
                with pytest.raises(GroundError, match=r"laptop-4\.pem expired"):
                    expiring.send({"type": "heartbeat"})
                assert cannot_command(expiring)
                with pytest.raises(GroundError, match="expired"):
                    expiring.latest("status", 1.5)
            finally:
                expiring.close()
            assert operator.send({"type": "heartbeat"}).accepted  # the others carry on
        finally:
            operator.close()
            revoked.close()


@pytest.mark.parametrize("mode", [0o777, 0o770, 0o1777])
def test_daemon_refuses_a_private_key_in_a_folder_others_may_write(
    tmp_path: Path, mode: int
) -> None:
    """A 0600 key is no safer than its folder: a writable one lets others swap the key."""
    make_all(tmp_path, "max1", ["laptop-1"], [])
    keys = tmp_path / "keys"
    keys.mkdir(mode=0o700)
    (tmp_path / "max1.key").rename(keys / "max1.key")
    security = _mtls(tmp_path).model_copy(update={"private_key": str(keys / "max1.key")})
    check_security(ZENOH, security)  # a 0600 key in a 0700 folder: fine
    keys.chmod(mode)
    try:
        with pytest.raises(
            ConfigError, match=r"security\.private_key: .*folder .*keys is writable by group"
        ):
            check_security(ZENOH, security)
    finally:
        keys.chmod(0o700)


def test_a_writable_folder_higher_up_is_refused_unless_sticky(tmp_path: Path) -> None:
    make_all(tmp_path / "etc" / "tls", "max1", ["laptop-1"], [])
    parent = tmp_path / "etc"
    try:
        parent.chmod(0o1777)  # like /tmp: nobody may rename what they do not own
        check_security(ZENOH, _mtls(parent / "tls"))
        parent.chmod(0o777)
        with pytest.raises(ConfigError, match=r"security\.ca_certificate: .*etc is writable"):
            check_security(ZENOH, _mtls(parent / "tls"))
    finally:
        parent.chmod(0o755)
