"""The `hiermap` command line.

Each area registers its commands from its own module (`register(app)`), and each command imports
its implementation inside the function body, so `hiermap --help` stays fast and a broken optional
dependency only breaks the command that needs it. One error handler (`main`) turns the library's
errors into a one-line message and exit code 2.
"""

from __future__ import annotations

import os

# One BLAS thread per process, set before numpy loads: the services run one process per stage on
# shared cores, multi-threaded OpenBLAS there made runs ~20x slower, and a different thread count
# may round differently, so `hiermap run` and the services must use the same setting.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import importlib  # noqa: E402
import logging  # noqa: E402
import sys  # noqa: E402

import typer  # noqa: E402

from hiermap import __version__  # noqa: E402
from hiermap.errors import HiermapError  # noqa: E402

app = typer.Typer(
    name="hiermap",
    help=(
        "Appearance-based hierarchical localization and mapping (Chen 2007) on Eclipse Zenoh.\n\n"
        "Typical session:\n\n"
        "  hiermap import carmen LOG.gz -o intel.mcap   # real log -> recording\n\n"
        "  hiermap sim -o jungle.mcap                   # simulated world with ground truth\n\n"
        "  hiermap run intel.mcap -o out.mcap           # the method, offline\n\n"
        "  hiermap eval out.mcap --json result.json     # precision/recall against peers\n\n"
        "  hiermap up --replay recordings/jungle.mcap   # the same through live Zenoh services"
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)

bench_app = typer.Typer(
    help="Benchmarks that print tables and ratios (codec, core, pipeline, lcai). Not timed tests.",
    no_args_is_help=True,
)
app.add_typer(bench_app, name="bench")

# Modules under services/cli/ that contribute commands; each has
# `register(app: typer.Typer, bench: typer.Typer)` and adds its commands (and `bench` subcommands).
_COMMAND_MODULES = (
    "recording", "importers", "sim", "method", "evaluation", "live", "lcai", "fleet", "collab",
)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"hiermap {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True, help="Print the version and exit."
    ),
    verbose: int = typer.Option(0, "--verbose", "-v", count=True, help="More logging (-v info, -vv debug)."),
) -> None:
    level = logging.WARNING if verbose == 0 else logging.INFO if verbose == 1 else logging.DEBUG
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def _register_all() -> None:
    for name in _COMMAND_MODULES:
        try:
            module = importlib.import_module(f"services.cli.{name}")
        except ModuleNotFoundError as exc:
            if exc.name == f"services.cli.{name}":
                continue  # that area has no commands yet
            raise
        module.register(app, bench_app)


_register_all()


PIPE_COLUMNS = "132"  # rich's width when writing to a pipe or a log (its own default is 80)


def main() -> None:
    """Console-script entry point: the single error handler of the CLI."""
    if "COLUMNS" not in os.environ and not (sys.stdout.isatty() or sys.stderr.isatty()):
        # piped or logged (the README's main job often is): 80 columns fold the tables' headings
        os.environ["COLUMNS"] = PIPE_COLUMNS
    try:
        rc = app(standalone_mode=False)
        sys.exit(rc if isinstance(rc, int) else 0)
    except HiermapError as exc:
        typer.secho(f"error: {exc}", fg=typer.colors.RED, err=True)
        sys.exit(2)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        typer.echo("aborted", err=True)
        sys.exit(130)
    except KeyboardInterrupt:
        sys.exit(130)
    except Exception as exc:
        # Usage errors from click (vendored by newer typer as typer._click): print them the click way.
        if hasattr(exc, "show") and isinstance(getattr(exc, "exit_code", None), int):
            exc.show()
            sys.exit(exc.exit_code)
        raise

if __name__ == "__main__":
    main()
