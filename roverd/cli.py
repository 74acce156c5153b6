"""roverd: the daemon's command line.

roverd --config /etc/roverd/rover.toml      run the daemon
roverd check-config /etc/roverd/rover.toml  validate a config and say what it sets
roverd demo [--seconds 60]                  the daemon on the built-in fake rover

Subcommands other than check-config are plugins: entry points of the group
``roverd.commands`` (``demo`` is ``roverd.tools.launch:demo``, which says which extra to
install when one of its packages is missing). The daemon's own code imports none of them.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence
from importlib.metadata import entry_points
from pathlib import Path

from roverd.config import RoverConfig, load_rover_config
from roverd.errors import ConfigError


def _check(path: Path) -> int:
    try:
        cfg = load_rover_config(path)
    except ConfigError as err:
        print(f"{err}", file=sys.stderr)
        return 2
    from roverd.link.zenoh_session import check_security  # noqa: PLC0415

    try:
        check_security(cfg.zenoh, cfg.security)
    except ConfigError as err:
        print(f"{err}", file=sys.stderr)
        return 2
    print(summary(cfg))
    return 0


def summary(cfg: RoverConfig) -> str:
    z = cfg.zenoh
    return "\n".join(
        [
            f"config OK: rover '{cfg.name}' at {cfg.rate_hz:g} Hz",
            f"  nav420   {cfg.nav420.port} ({cfg.nav420.framing}, {cfg.nav420.baud} baud, "
            f"{cfg.nav420.rate_hz} Hz)",
            f"  maestro  {cfg.maestro.port} ({cfg.maestro.protocol}, channels "
            f"{[c.channel for c in cfg.maestro.channels()]})",
            f"  zenoh    {z.mode}, listen {z.listen}, connect {z.connect}, "
            f"multicast scouting {'on' if z.multicast_scouting else 'off'}",
            f"  keys     rover/{cfg.name}/{{cmd,telemetry,status,alive}}",
            f"  security {cfg.security.mode}: operators {cfg.security.operators}, "
            f"observers {cfg.security.observers}",
            f"  adaptation {'on' if cfg.controller.adaptation.enabled else 'off'}",
        ]
    )


def _run(path: Path) -> int:
    from roverd.logs import configure_logging  # noqa: PLC0415

    try:
        cfg = load_rover_config(path)
    except ConfigError as err:
        print(f"roverd: {err}", file=sys.stderr)
        return 2
    configure_logging()
    import structlog  # noqa: PLC0415

    from roverd.loop.realtime import limit_footprint  # noqa: PLC0415

    footprint = limit_footprint()  # before Zenoh, numpy or the daemon start a thread
    structlog.get_logger("roverd").info("process footprint limited", **footprint)
    from roverd.daemon import Daemon  # noqa: PLC0415 (zenoh and serial only to run)

    try:
        daemon = Daemon(cfg)
    except ConfigError as err:
        print(f"roverd: {err}", file=sys.stderr)
        return 2
    except Exception as err:
        print(f"roverd: start-up failed: {err}", file=sys.stderr)
        return 1
    return daemon.run()


PLUGIN_GROUP = "roverd.commands"


def main(argv: Sequence[str] | None = None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if args and args[0] == "check-config":
        parser = argparse.ArgumentParser(prog="roverd check-config")
        parser.add_argument("config", type=Path)
        return _check(parser.parse_args(args[1:]).config)
    plugins = {ep.name: ep for ep in entry_points(group=PLUGIN_GROUP)}
    if args and args[0] in plugins:
        command: Callable[[list[str]], int] = plugins[args[0]].load()
        return command(args[1:])
    parser = argparse.ArgumentParser(
        prog="roverd",
        description=__doc__.split("\n")[0],
        epilog=f"subcommands: check-config PATH{''.join(', ' + name for name in sorted(plugins))}",
    )
    parser.add_argument("--config", type=Path, required=True, help="rover config (TOML)")
    return _run(parser.parse_args(args).config)


if __name__ == "__main__":
    sys.exit(main())
