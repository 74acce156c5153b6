"""The shipped programs' console scripts: each program's module, loaded and run, with a
clear message when a package of an extra it needs is not installed.

Every program ships in the base install (it is small), but a rover's install has the
daemon's packages only: ``roverd-sim`` there would end in a traceback about scipy. The
scripts come here instead, and a missing package of an extra ends in one line naming the
extra to install and exit status 2. Any other missing module is a fault and is raised.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable

# the packages of pyproject.toml's extras, by import name, and the extra that brings each
EXTRA_OF = {
    "mujoco": "sim",
    "scipy": "sim",
    "control": "sim",
    "matplotlib": "sim",  # ground has it too
    "aiohttp": "ground",
    "foxglove": "ground",
}


def install_hint(extra: str) -> str:
    """How to install an extra (roverd is installed from a checkout, not an index)."""
    return f"install roverd's {extra} extra (pip install '.[{extra}]' in a checkout)"


def run(program: str, module: str, argv: list[str] | None = None) -> int:
    """``module.main()`` (with ``argv`` when given), or 2 with the extra to install when one
    of its packages is missing."""
    try:
        main: Callable[..., int] = importlib.import_module(module).main
        return main() if argv is None else main(argv)
    except ModuleNotFoundError as err:
        extra = EXTRA_OF.get((err.name or "").split(".")[0])
        if extra is None:
            raise
        print(
            f"{program}: needs {err.name}, which is not installed: {install_hint(extra)}",
            file=sys.stderr,
        )
        return 2


def demo(argv: list[str]) -> int:
    """``roverd demo``: a subcommand of ``roverd`` (the entry-point group ``roverd.commands``)."""
    return run("roverd demo", "roverd.tools.demo", argv)


def roverctl() -> int:
    return run("roverctl", "roverd.tools.roverctl")


def sim() -> int:
    return run("roverd-sim", "roverd.tools.sim_cli")


def hil() -> int:
    return run("roverd-hil", "roverd.tools.hil")


def replay() -> int:
    return run("roverd-replay", "roverd.tools.replay_cli")


def sysid() -> int:
    return run("roverd-sysid", "roverd.tools.sysid_cli")


def report() -> int:
    return run("roverd-report", "roverd.tools.report")


def nav420() -> int:
    return run("roverd-nav420", "roverd.tools.nav420_cli")
