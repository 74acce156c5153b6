"""roverctl: drive and watch a rover from the ground-station laptop.

    roverctl [--rover max1] [--connect tcp/192.0.2.5:7447] COMMAND ...

    take | release                                  (control: one station at a time)
    arm | disarm | reset
    estop [--all]                                   (--all: every rover reachable; who answered)
    list [--json]                                   (every rover on the network: mode, health)
    mode HOLD|MANUAL|AUTO|PATH
    drive --speed M_S --heading DEG [--seconds N]   (AUTO; keeps a heartbeat; HOLD on exit)
    manual --throttle X --steer Y [--seconds N]     (MANUAL, normalised -1..1)
    sysid throttle-steps|steering-steps             (MANUAL identification manoeuvre, section 5.1)
    adapt on|off|reset
    path upload FILE                                (CSV/JSON north_m, east_m, speed_m_s;
                                                     or lat/lon CSV or GeoJSON, converted here)
    status [--json]
    watch                                           (live telemetry, one line a second)
    record FILE.mcap                                (telemetry and status into an MCAP log)
    console [--port 8080] [--host 127.0.0.1]        (the operator's console in a browser)
    foxglove [--port 8765] [--host 127.0.0.1]       (live telemetry to a Foxglove server)

--take sends take first (and release when done): commands that move or configure
the rover need control; estop never does (any operator, always).

Exit codes: 0 done, 1 refused or no answer (the reason is printed), 2 usage.
"""

from __future__ import annotations

import argparse
import json
import math
import signal
import sys
import threading
import time
from pathlib import Path
from types import FrameType
from typing import Any

from roverd.log.flightlog import FlightRecorder
from roverd.log.foxglove_schemas import pose_messages
from roverd.loop.manoeuvres import manoeuvre_duration
from roverd.tools.certs import CA_DAYS, LEAF_DAYS, CertError, add_station, describe, make_all
from roverd.tools.ground import (
    Answer,
    Credentials,
    GroundError,
    GroundStation,
    client_config,
    default_station_name,
    estop_all,
    fleet,
)
from roverd.tools.waypoints import parse as parse_waypoints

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
    p.add_argument(
        "--station", help="this ground station's name (default: the --user name, else host name)"
    )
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
    for name in ("arm", "disarm", "reset", "take", "release"):
        sub.add_parser(name)
    estop = sub.add_parser("estop")
    estop.add_argument("--all", action="store_true", help="every rover reachable")
    listing = sub.add_parser("list", help="every rover on the network, its mode and health")
    listing.add_argument("--json", action="store_true")
    listing.add_argument("--wait", type=float, default=1.5, help="how long to gather status [s]")
    console = sub.add_parser("console", help="the operator's console, served to a browser")
    console.add_argument("--host", default="127.0.0.1", help="bind address (default loopback)")
    console.add_argument("--port", type=int, default=8080)
    console.add_argument("--open", action="store_true", help="open it in the default browser")
    fox = sub.add_parser("foxglove", help="bridge telemetry and status to a Foxglove server")
    fox.add_argument("--host", default="127.0.0.1")
    fox.add_argument("--port", type=int, default=8765)
    fox.add_argument("--seconds", type=float)
    mode = sub.add_parser("mode")
    mode.add_argument("mode", choices=["HOLD", "MANUAL", "AUTO", "PATH"], type=str.upper)
    drive = sub.add_parser("drive")
    drive.add_argument("--speed", type=float, required=True, help="m/s")
    drive.add_argument(
        "--heading",
        type=float,
        required=True,
        help="degrees, 0 = north, clockwise (0-360; -90 is 270)",
    )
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
    path.add_argument(
        "--speed", type=float, default=1.0, help="m/s where a geographic file gives none"
    )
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


def load_path_file(
    path: Path, gs: GroundStation | None = None, default_speed_m_s: float = 1.0
) -> list[list[float]]:
    """Local rows as they are; latitude/longitude through the rover's published origin."""
    waypoints = parse_waypoints(path.read_text(), path.name, default_speed_m_s)
    if not waypoints.geographic:
        return waypoints.local(None)
    status = gs.latest("status", 3.0) if gs is not None else None
    if gs is not None and status is None:
        raise GroundError(f"rover/{gs.rover} published no status (its origin) within 3 s")
    return waypoints.local(status.get("origin") if status else None)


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
        *format_process(status.get("process")),
    ]
    return "\n".join(lines)


# the Status's process settings as roverctl names them, and how it shows the requested value
PROCESS_SETTINGS = {
    "realtime": ("SCHED_FIFO", "priority {}"),
    "memory_locked": ("memory lock", "{}"),
    "cpu_pinned": ("CPU pin", "CPU {}"),
    "cpu_latency": ("wake-up latency", "{} us"),
    "gc_frozen": ("gc freeze", "{}"),
}


def format_process(process: dict[str, Any] | None) -> list[str]:
    """One line of what took effect; a second naming each refusal and its reason."""
    if process is None:
        return ["  process: not reported (a runner that applies no process settings)"]
    parts, refusals = [], []
    for key, (name, value) in PROCESS_SETTINGS.items():
        setting = process.get(key) or {}
        state = setting.get("state", "?")
        requested = setting.get("requested")
        shown = "" if requested is None else " " + value.format(requested)
        parts.append(f"{name}{shown} {state}")
        if state == "refused":
            refusals.append(f"{name}: {setting.get('reason')}")
    lines = [f"  process: {', '.join(parts)}"]
    if refusals:
        lines.append(f"  refused: {'; '.join(refusals)}")
    return lines


def _triple(values: Any) -> str:
    if not values:
        return "-"
    return "/".join(f"{v:.0f}" for v in values)


def heading_deg(heading_rad: float) -> float:
    """A heading as the console and roverctl show it: degrees 0-360, north 0, clockwise."""
    return math.degrees(heading_rad) % 360.0


def format_telemetry(t: dict[str, Any]) -> str:
    return (
        f"{t['mode']:8} V {t['speed_m_s']:+5.2f} m/s (ref {t['speed_ref_m_s']:+5.2f})  "
        f"hdg {heading_deg(t['heading_rad']):5.1f} deg "
        f"(ref {heading_deg(t['heading_ref_rad']):5.1f})  "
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
        path,
        {"source": "roverctl", "rover": gs.rover, "station": gs.station},
        "",
        epoch_offset_ns=0,  # it logs the wall clock's times as they are
        clock_ns=time.time_ns,
    )

    origin: dict[str, Any] = {}

    def on_status(message: dict[str, Any]) -> None:
        origin.update(message.get("origin") or {})
        recorder.log("/status", time.time_ns(), message)

    def on_telemetry(message: dict[str, Any]) -> None:
        t_ns = time.time_ns()
        recorder.log("/telemetry", t_ns, message)
        poses = pose_messages(
            t_ns,
            float(message["north_m"]),
            float(message["east_m"]),
            float(message["heading_rad"]),
            origin or None,
        )
        for topic, pose in poses.items():
            recorder.log(topic, t_ns, pose)

    gs.subscribe("telemetry", on_telemetry)
    gs.subscribe("status", on_status)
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
    if cmd == "estop" and args.all:
        return estop_everyone(gs)
    if cmd == "estop":
        return _answer(gs.estop(), cmd)
    if cmd in ("arm", "disarm", "reset", "take", "release"):
        return _answer(gs.send({"type": cmd}), cmd)
    if cmd == "list":
        return list_rovers(gs, args.json, args.wait)
    if cmd == "console":
        from roverd.tools.console.server import serve  # noqa: PLC0415 (aiohttp only here)

        return serve(gs, args.host, args.port, open_browser=args.open)
    if cmd == "foxglove":
        from roverd.tools.foxglove_bridge import bridge  # noqa: PLC0415

        return bridge(gs, args.host, args.port, args.seconds)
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
        points = load_path_file(args.file, gs, args.speed)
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


def list_rovers(gs: GroundStation, as_json: bool, wait_s: float) -> int:
    rovers = fleet(gs, wait_s)
    if as_json:
        print(
            json.dumps(
                [
                    {"rover": r.name, "mode": r.mode, "health": r.health, "status": r.status}
                    for r in rovers
                ],
                indent=2,
            )
        )
    elif not rovers:
        print("no rovers answered (check --connect)", file=sys.stderr)
    for r in [] if as_json else rovers:
        print(f"{r.name:16} {r.mode:9} {r.health}")
    return 0 if rovers else 1


def estop_everyone(gs: GroundStation) -> int:
    """ESTOP every rover seen alive; print who answered; 1 unless all did."""
    names = gs.rovers(timeout_s=1.0)
    if gs.rover not in names:
        names.append(gs.rover)  # the named one too, in case it is not discoverable
    results = estop_all(gs, sorted(names))
    failed = 0
    for name, result in results.items():
        if isinstance(result, Answer) and result.accepted:
            print(f"{name}: ESTOP accepted (mode {result.mode})")
        else:
            failed += 1
            why = result.reason if isinstance(result, Answer) else str(result)
            print(f"{name}: ESTOP NOT CONFIRMED: {why}", file=sys.stderr)
    return 1 if failed else 0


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
    # with user/password, the rover knows a station by its user name (its access list binds
    # the keys to it): a command under the host name would be dropped
    station = args.station or args.user or default_station_name()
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
