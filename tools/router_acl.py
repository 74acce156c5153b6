"""Print the access list a Zenoh router between the stations and a rover must enforce.

    python -m roverd.tools.router_acl /etc/roverd/rover.toml > acl.json5

The output is the ``access_control`` object of zenohd's configuration (JSON,
which is JSON5): each operator and observer gets exactly the keys the rover
would give it peer to peer, the rover's certificate (or user) the mirror
image. See ``docs/security-guide.md``, "Through a router".
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from roverd.config import load_rover_config
from roverd.errors import ConfigError
from roverd.link.zenoh_access import router_access_control


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("config", type=Path, help="the rover's configuration (TOML)")
    args = parser.parse_args(argv)
    try:
        cfg = load_rover_config(args.config)
    except ConfigError as err:
        print(f"router_acl: {err}", file=sys.stderr)
        return 2
    if cfg.security.mode == "none":
        print("router_acl: security.mode = none: nothing to enforce", file=sys.stderr)
        return 2
    print(json.dumps(router_access_control(cfg.name, cfg.security), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
