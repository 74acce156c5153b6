"""The programs' console scripts name the extra a missing package belongs to."""

from __future__ import annotations

import sys
import types

import pytest

from roverd.tools import launch


def _module_whose_main(monkeypatch: pytest.MonkeyPatch, main: object) -> str:
    module = types.ModuleType("roverd_test_program")
    module.main = main  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, module.__name__, module)
    return module.__name__


def _missing(name: str) -> object:
    def main() -> int:
        raise ModuleNotFoundError(f"No module named {name!r}", name=name)

    return main


@pytest.mark.parametrize(
    ("package", "extra"),
    [("scipy", "sim"), ("mujoco", "sim"), ("scipy.optimize", "sim"), ("aiohttp", "ground")],
)
def test_a_missing_package_of_an_extra_names_the_extra(
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
    package: str,
    extra: str,
) -> None:
    module = _module_whose_main(monkeypatch, _missing(package))
    assert launch.run("roverd-sim", module) == 2
    assert capsys.readouterr().err == (
        f"roverd-sim: needs {package}, which is not installed: install roverd's {extra} extra "
        f"(pip install '.[{extra}]' in a checkout)\n"
    )


def test_any_other_missing_module_is_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    module = _module_whose_main(monkeypatch, _missing("roverd.no_such_module"))
    with pytest.raises(ModuleNotFoundError):
        launch.run("roverd-sim", module)


def test_the_programs_exit_status_is_passed_on(monkeypatch: pytest.MonkeyPatch) -> None:
    assert launch.run("x", _module_whose_main(monkeypatch, lambda: 7)) == 7


def test_every_console_script_goes_through_the_launcher() -> None:
    from importlib.metadata import entry_points  # noqa: PLC0415

    scripts = {ep.name: ep.value for ep in entry_points(group="console_scripts")}
    programs = ["roverctl", "roverd-sim", "roverd-hil", "roverd-replay", "roverd-sysid",
                "roverd-report", "roverd-nav420"]  # fmt: skip
    for program in programs:
        assert scripts[program].startswith("roverd.tools.launch:"), program
        target = getattr(launch, scripts[program].split(":")[1])
        assert callable(target)


def test_roverd_finds_its_subcommands_as_entry_points(capsys: pytest.CaptureFixture[str]) -> None:
    from roverd import cli  # noqa: PLC0415

    with pytest.raises(SystemExit) as exited:
        cli.main(["demo", "--help"])
    assert exited.value.code == 0
    assert "usage: roverd demo" in capsys.readouterr().out


def test_a_subcommand_whose_package_is_missing_names_the_extra(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    seen: list[list[str]] = []

    def main(argv: list[str]) -> int:
        seen.append(argv)
        raise ModuleNotFoundError("No module named 'mujoco'", name="mujoco")

    module = _module_whose_main(monkeypatch, main)
    assert launch.run("roverd demo", module, ["--seconds", "1"]) == 2
    assert seen == [["--seconds", "1"]]  # the subcommand's arguments reach its main
    assert capsys.readouterr().err.startswith("roverd demo: needs mujoco, which is not installed")


def test_roverds_subcommands_go_through_the_launcher() -> None:
    from importlib.metadata import entry_points  # noqa: PLC0415

    commands = {ep.name: ep.value for ep in entry_points(group="roverd.commands")}
    assert commands["demo"] == "roverd.tools.launch:demo"
