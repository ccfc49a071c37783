"""The CLI loads on demand: `px4mix --help` and `inspect` import none of the heavy packages, and the table of
commands that makes that possible says what the command modules really register."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from px4mix import cli

REPO = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "onnx", "onnxruntime", "matplotlib", "scipy", "pymavlink", "mavsdk", "pandas", "pyarrow", "ray")


def _modules_loaded_by(argv: list[str], stdout: Path | None = None) -> tuple[int, set[str]]:
    """Run px4mix's main with argv in a fresh interpreter; its exit code and the top-level packages it imported
    (its standard output is written to ``stdout`` when given)."""
    probe = (
        "import json, sys\n"
        "from px4mix.cli import main\n"
        "try:\n"
        f"    code = main({argv!r})\n"
        "except SystemExit as e:\n"
        "    code = e.code\n"
        "sys.stdout.flush()\n"
        "sys.stderr.write('\\n' + json.dumps([code, sorted({m.split('.')[0] for m in sys.modules})]))\n"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, env=env, timeout=120)
    code, mods = json.loads(out.stderr.strip().splitlines()[-1])
    if stdout is not None:
        stdout.write_text(out.stdout)
    return code, set(mods)


def test_help_imports_no_heavy_package():
    code, mods = _modules_loaded_by(["--help"])
    assert code == 0
    assert not mods & set(HEAVY), f"--help imported {sorted(mods & set(HEAVY))}"


# quadrotor_local is one of the logs gap can diagnose: its supports.gap runs gap's nominal check (filters included)
@pytest.mark.parametrize("name", ["robologs_short_hops.ulg", "quadrotor_local.ulg"])
def test_inspect_of_a_ulog_imports_no_heavy_package(shared_logs, name, tmp_path):
    out = tmp_path / "inspect.json"
    code, mods = _modules_loaded_by(["inspect", str(shared_logs / "px4" / name), "--json"], stdout=out)
    assert code == 0
    assert not mods & set(HEAVY), f"inspect imported {sorted(mods & set(HEAVY))}"
    assert "pyulog" in mods  # it did read the log
    if name == "quadrotor_local.ulg":
        assert json.loads(out.read_text())["supports"]["gap"]["supported"] is True


def _registered(parser: argparse.ArgumentParser) -> dict[str, str]:
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {c.dest: c.help for c in sub._choices_actions}


def test_command_table_matches_what_the_modules_register():
    real = _registered(cli.build_parser(every_module=True))
    table = {name: help_line for name, (_, help_line) in cli.COMMANDS.items()}
    assert real == table, "update px4mix.cli.COMMANDS to match the command modules"
    for name, (module, _) in cli.COMMANDS.items():  # each command really lives in the module the table names
        assert name in _registered(cli.build_parser(name)), name
        assert module in cli.COMMAND_MODULES


def test_lazy_parser_runs_the_chosen_command_and_rejects_unknown_ones(capsys):
    assert cli.main(["inspect", "/nonexistent/x.ulg"]) == 3  # the real inspect parser ran: missing input -> 3
    with pytest.raises(SystemExit) as e:
        cli.main(["no-such-command"])
    assert e.value.code == 2
    assert "invalid choice: 'no-such-command'" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["fit", "gap", "serve", "verify", "sim-batch"])
def test_each_subcommand_help_still_shows_its_own_options(command):
    out = subprocess.run([sys.executable, "-m", "px4mix", command, "--help"], capture_output=True, text=True,
                         env={**os.environ, "PYTHONPATH": str(REPO)}, timeout=120)
    assert out.returncode == 0, out.stderr
    assert f"usage: px4mix {command}" in out.stdout and "--" in out.stdout.split("options:")[-1]
