"""``roverctl``: drive and watch a rover from the ground-station laptop.

    roverctl [--rover max1] [--connect tcp/192.0.2.5:7447] COMMAND ...

    take | release                                  (control: one station at a time)
    arm | disarm | estop | reset
    mode HOLD|MANUAL|AUTO|PATH
    drive --speed M_S --heading DEG [--seconds N]   (AUTO; keeps a heartbeat; HOLD on exit)
    manual --throttle X --steer Y [--seconds N]     (MANUAL, normalised -1..1)
    sysid throttle-steps|steering-steps             (MANUAL identification manoeuvre, section 5.1)
    adapt on|off|reset
    path upload FILE                                (CSV or JSON rows: north_m, east_m, speed_m_s)
    status [--json]
    watch                                           (live telemetry, one line a second)
    record FILE                                     (telemetry and status as JSON lines)

--take sends take first (and release when done): commands that move or configure
the rover need control; estop never does (any operator, always).

Exit codes: 0 done, 1 refused or no answer (the reason is printed), 2 usage.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from roverd.flightlog import FlightRecorder
from roverd.sysid import manoeuvre_duration
from roverd.tools.certs import CA_DAYS, LEAF_DAYS, CertError, add_station, describe, make_all
from roverd.tools.ground import (
    Answer,
    Credentials,
    GroundError,
    GroundStation,
    client_config,
    default_station_name,
)

SETPOINT_PERIOD_S = 0.1  # 10 Hz: well inside the rover's 0.5 s command timeout


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="roverctl",
        description=__doc__.split("\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="\n".join(__doc__.split("\n")[4:]),
    )
    p.add_argument("--rover", default="max1", help="rover name (key space rover/<name>/...)")
    p.add_argument(
        "--connect",
        action="append",
        default=None,
        help="rover endpoint, e.g. tcp/192.0.2.5:7447 (repeatable)",
    )
    p.add_argument("--station", help="this ground station's name (default: host name)")
    p.add_argument("--timeout", type=float, default=2.0, help="answer timeout [s]")
    p.add_argument(
        "--tls-dir",
        type=Path,
        help="mutual TLS: ca.pem and <station>.pem/.key in this folder (roverctl certs)",
    )
    p.add_argument("--user", help="user/password authentication: the user name")
    p.add_argument("--password-file", type=Path, help="... and a file holding the password")
    sub = p.add_subparsers(dest="command", required=True)
    certs = sub.add_parser(
        "certs",
        help="certificates: DIR --rover R --station S... | add-station DIR --station S | show DIR",
    )
    certs.add_argument("cert_args", nargs="+", metavar="[add-station|show] DIR")
    certs.add_argument("--rover", dest="cert_rover")
    certs.add_argument("--station", dest="cert_stations", action="append", default=[])
    certs.add_argument("--host", action="append", default=[], help="rover host name or address")
    certs.add_argument("--days", type=float, default=LEAF_DAYS, help="leaf validity [days]")
    certs.add_argument("--ca-days", type=float, default=CA_DAYS, help="new CA's validity [days]")
    p.add_argument("--take", action="store_true", help="take control first, release it when done")
    for name in ("arm", "disarm", "estop", "reset", "take", "release"):
        sub.add_parser(name)
    mode = sub.add_parser("mode")
    mode.add_argument("mode", choices=["HOLD", "MANUAL", "AUTO", "PATH"], type=str.upper)
    drive = sub.add_parser("drive")
    drive.add_argument("--speed", type=float, required=True, help="m/s")
    drive.add_argument("--heading", type=float, required=True, help="degrees, 0 = north, cw")
    drive.add_argument("--seconds", type=float, help="then HOLD (default: until Ctrl-C)")
    manual = sub.add_parser("manual")
    manual.add_argument("--throttle", type=float, required=True)
    manual.add_argument("--steer", type=float, required=True)
    manual.add_argument("--seconds", type=float)
    adapt = sub.add_parser("adapt")
    adapt.add_argument("action", choices=["on", "off", "reset"])
    path = sub.add_parser("path")
    path.add_argument("action", choices=["upload"])
    path.add_argument("file", type=Path)
    path.add_argument("--lookahead", type=float, default=2.0)
    status = sub.add_parser("status")
    status.add_argument("--json", action="store_true")
    sub.add_parser("watch")
    sysid = sub.add_parser("sysid", help="run an identification manoeuvre (MANUAL)")
    sysid.add_argument("manoeuvre", choices=["throttle-steps", "steering-steps"])
    record = sub.add_parser("record")
    record.add_argument("file", type=Path)
    record.add_argument("--seconds", type=float)
    return p


def _answer(answer: Answer, what: str) -> int:
    if answer.accepted:
        print(f"{what}: accepted (mode {answer.mode})")
        return 0
    print(f"{what}: refused: {answer.reason} (mode {answer.mode})", file=sys.stderr)
    return 1


def load_path_file(path: Path) -> list[list[float]]:
    text = path.read_text()
    if path.suffix.lower() == ".json":
        rows = json.loads(text)
        if isinstance(rows, dict):
            rows = rows["points"]
    else:
        rows = [
            r
            for r in csv.reader(
                line
                for line in text.splitlines()
                if line.strip() and not line.lstrip().startswith("#")
            )
        ]
    points = [[float(v) for v in row[:3]] for row in rows]
    if any(len(p) != 3 for p in points):
        raise ValueError("each row needs north_m, east_m, speed_m_s")
    return points


class _Stop:
    def __init__(self) -> None:
        self.flag = threading.Event()
        signal.signal(signal.SIGINT, self._set)
        signal.signal(signal.SIGTERM, self._set)

    def _set(self, signum: int, frame: FrameType | None) -> None:
        self.flag.set()


def stream_setpoints(
    gs: GroundStation,
    mode: str,
    command: dict[str, Any],
    seconds: float | None,
    *,
    enter: bool = True,
) -> int:
    """Enter ``mode``, stream ``command`` (a heartbeat too) until done, then HOLD."""
    if enter:
        entered = gs.send({"type": "mode", "mode": mode})
        if not entered.accepted:
            return _answer(entered, f"mode {mode}")
    stop = _Stop()
    end = None if seconds is None else time.monotonic() + seconds
    code = 0
    try:
        while not stop.flag.is_set() and (end is None or time.monotonic() < end):
            answer = gs.send(command)
            if not answer.accepted:
                code = _answer(answer, command["type"])
                break
            stop.flag.wait(SETPOINT_PERIOD_S)
    finally:
        held = gs.send({"type": "mode", "mode": "HOLD"})
        print(
            f"stopped streaming; HOLD {'accepted' if held.accepted else 'refused: ' + held.reason}"
        )
    return code


def run_manoeuvre(gs: GroundStation, name: str) -> int:
    """MANUAL, start the manoeuvre, keep the heartbeat for its length, then HOLD."""
    entered = gs.send({"type": "mode", "mode": "MANUAL"})
    if not entered.accepted:
        return _answer(entered, "mode MANUAL")
    started = gs.send({"type": "sysid", "manoeuvre": name})
    if not started.accepted:
        return _answer(started, f"sysid {name}")
    seconds = manoeuvre_duration(name)
    print(f"sysid {name}: running for {seconds:.0f} s (Ctrl-C stops it)", flush=True)
    return stream_setpoints(gs, "MANUAL", {"type": "heartbeat"}, seconds, enter=False)


def format_status(status: dict[str, Any]) -> str:
    loop = status.get("loop", {})
    nav = status.get("nav420", {})
    servo = status.get("maestro", {})
    age = nav.get("age_of_last_sample_s")
    lines = [
        f"rover {status.get('rover')}  mode {status.get('mode')}"
        + ("  E-STOP LATCHED" if status.get("estop_latched") else ""),
        f"  failsafes: {', '.join(status.get('failsafes', [])) or 'none'}",
        f"  last transition: {status.get('last_transition')}",
        f"  nav420: connected {nav.get('connected')}, {nav.get('packet_rate_hz', 0):.0f} Hz, "
        f"last sample {'-' if age is None else f'{age * 1000:.0f} ms'} ago, "
        f"checksum errors {nav.get('checksum_errors')}",
        f"  maestro: connected {servo.get('connected')}, errors seen {servo.get('errors_seen')}, "
        f"serial timeouts {servo.get('serial_timeouts_seen')}",
        f"  loop: period error p50/p99/max {_triple(loop.get('period_error_us'))} us, "
        f"exec {_triple(loop.get('exec_time_us'))} us, overruns {loop.get('overruns')}",
        f"  adaptation: {status.get('adaptation')}",
        f"  stations: {', '.join(status.get('stations', [])) or 'none'}",
    ]
    return "\n".join(lines)


def _triple(values: Any) -> str:
    if not values:
        return "-"
    return "/".join(f"{v:.0f}" for v in values)


def format_telemetry(t: dict[str, Any]) -> str:
    return (
        f"{t['mode']:8} V {t['speed_m_s']:+5.2f} m/s (ref {t['speed_ref_m_s']:+5.2f})  "
        f"hdg {math.degrees(t['heading_rad']):6.1f} deg "
        f"(ref {math.degrees(t['heading_ref_rad']):6.1f})  "
        f"r {math.degrees(t['yaw_rate_rad_s']):+5.1f} deg/s  "
        f"N {t['north_m']:7.1f} E {t['east_m']:7.1f}  thr {t['throttle'][0]:+.2f} "
        f"steer {math.degrees(t['steer_rad'][0]):+5.1f} deg  |W| {t['weight_norm_speed']:.2f}/"
        f"{t['weight_norm_yaw']:.2f}"
        + (f"  FAILSAFE {'; '.join(t['failsafes'])}" if t["failsafes"] else "")
    )


def watch(gs: GroundStation) -> int:
    latest: dict[str, Any] = {}
    gs.subscribe("telemetry", latest.update)
    stop = _Stop()
    while not stop.flag.wait(1.0):
        print(format_telemetry(latest) if latest else "(no telemetry yet)", flush=True)
    return 0


def record(gs: GroundStation, path: Path, seconds: float | None) -> int:
    """Telemetry and status as received, into an MCAP flight log (Foxglove opens it)."""
    recorder = FlightRecorder(
        path, {"source": "roverctl", "rover": gs.rover, "station": gs.station}, ""
    )

    def writer(topic: str) -> Any:
        def write(message: dict[str, Any]) -> None:
            recorder.log(topic, time.time_ns(), message)

        return write

    gs.subscribe("telemetry", writer("/telemetry"))
    gs.subscribe("status", writer("/status"))
    stop = _Stop()
    stop.flag.wait(seconds)
    recorder.close()
    print(
        f"recorded {recorder.stats.written} messages to {path} ({recorder.stats.dropped} dropped)",
        file=sys.stderr,
    )
    return 0


def run(args: argparse.Namespace, gs: GroundStation) -> int:
    cmd = args.command
    if cmd == "estop":
        return _answer(gs.estop(), cmd)
    if cmd in ("arm", "disarm", "reset", "take", "release"):
        return _answer(gs.send({"type": cmd}), cmd)
    if cmd == "mode":
        return _answer(gs.send({"type": "mode", "mode": args.mode}), f"mode {args.mode}")
    if cmd == "adapt":
        return _answer(gs.send({"type": "adapt", "action": args.action}), f"adapt {args.action}")
    if cmd == "drive":
        heading = math.radians(math.remainder(args.heading, 360.0))
        return stream_setpoints(
            gs,
            "AUTO",
            {"type": "drive", "speed_m_s": args.speed, "heading_rad": heading},
            args.seconds,
        )
    if cmd == "manual":
        return stream_setpoints(
            gs,
            "MANUAL",
            {"type": "manual", "throttle": args.throttle, "steer": args.steer},
            args.seconds,
        )
    if cmd == "path":
        points = load_path_file(args.file)
        answer = gs.send({"type": "path", "points": points, "lookahead_m": args.lookahead})
        return _answer(answer, f"path upload ({len(points)} points)")
    if cmd == "sysid":
        return run_manoeuvre(gs, args.manoeuvre)
    if cmd == "status":
        if not gs.rover_alive():
            raise GroundError(f"no such rover: nothing answers as rover/{args.rover}")
        status = gs.latest("status", timeout_s=3.0)
        if status is None:
            raise GroundError(f"rover/{args.rover} is alive but published no status within 3 s")
        print(json.dumps(status, indent=2) if args.json else format_status(status))
        return 0
    if cmd == "watch":
        return watch(gs)
    return record(gs, args.file, args.seconds)


def credentials(args: argparse.Namespace, station: str) -> Credentials:
    if args.tls_dir is not None:
        d = args.tls_dir
        return Credentials(str(d / "ca.pem"), str(d / f"{station}.pem"), str(d / f"{station}.key"))
    if args.user:
        password = args.password_file.read_text().strip() if args.password_file else ""
        return Credentials(user=args.user, password=password)
    return Credentials()


def certs(args: argparse.Namespace) -> int:
    """``certs DIR``, ``certs add-station DIR`` or ``certs show DIR``."""
    action, *rest = args.cert_args
    if action not in ("add-station", "show"):
        action, rest = "init", args.cert_args
    if len(rest) != 1:
        print("roverctl certs: give one directory", file=sys.stderr)
        return 2
    directory = Path(rest[0])
    try:
        if action == "show":
            for path in sorted(directory.glob("*.pem")):
                print(json.dumps(describe(path)))
            return 0
        if (action == "init" and not args.cert_rover) or (
            action == "add-station" and not args.cert_stations
        ):
            print("roverctl certs: DIR needs --rover; add-station needs --station", file=sys.stderr)
            return 2
        if action == "add-station":
            written = [add_station(directory, s, args.days) for s in args.cert_stations]
        else:
            written = make_all(
                directory, args.cert_rover, args.cert_stations, args.host, args.days, args.ca_days
            )
    except CertError as err:
        print(f"roverctl certs: {err}", file=sys.stderr)
        return 1
    for path in written:
        print(path)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "certs":
        return certs(args)
    station = args.station or default_station_name()
    default = "tls/127.0.0.1:7447" if args.tls_dir else "tcp/127.0.0.1:7447"
    connect = args.connect or [default]
    try:
        config = client_config(connect, credentials=credentials(args, station))
        with GroundStation(args.rover, connect, station, args.timeout, config=config) as gs:
            if not args.take:
                return run(args, gs)
            taken = gs.take()
            if not taken.accepted:
                return _answer(taken, "take")
            try:
                return run(args, gs)
            finally:
                gs.release()
    except GroundError as err:
        print(f"roverctl: {err}", file=sys.stderr)
        return 1
    except (OSError, ValueError) as err:
        print(f"roverctl: {err}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
