"""The core library must not pull in the transport or the wire contract (architecture.md)."""

import subprocess
import sys


def test_hiermap_does_not_import_zenoh_schemas_or_services() -> None:
    code = (
        "import sys, pkgutil, importlib, hiermap\n"
        "for m in pkgutil.walk_packages(hiermap.__path__, 'hiermap.'):\n"
        "    importlib.import_module(m.name)\n"
        "bad = [m for m in sys.modules if m.split('.')[0] in ('zenoh', 'schemas', 'services')]\n"
        "print(','.join(bad))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "", f"hiermap imported: {out.stdout.strip()}"


def test_cli_version() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "--version"], capture_output=True, text=True, check=True
    )
    assert out.stdout.startswith("hiermap ")


def test_cli_usage_error_is_a_message_not_a_traceback() -> None:
    out = subprocess.run(
        [sys.executable, "-m", "services.cli", "no-such-command"], capture_output=True, text=True
    )
    assert out.returncode == 2
    assert "No such command" in out.stderr
    assert "Traceback" not in out.stderr


def test_cli_exit_codes_of_commands_reach_the_shell() -> None:
    # typer with standalone_mode=False returns typer.Exit's code instead of raising it.
    code = (
        "import sys, typer\n"
        "from services import cli\n"
        "@cli.app.command('exit-three', hidden=True)\n"
        "def _e() -> None:\n"
        "    raise typer.Exit(3)\n"
        "sys.argv = ['hiermap', 'exit-three']\n"
        "cli.main()\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 3, out.stderr
