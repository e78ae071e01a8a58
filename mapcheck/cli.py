"""The ``mapcheck`` command line: a thin click layer over the library.

``main(argv)`` is testable in-process. A MapcheckError becomes one line on stderr,
``mapcheck: error: <what>, <where>, <what to do>``, with exit code 2 (bad input) or 1 (failed run);
``--debug`` shows the traceback instead. SIGINT / SIGTERM end a run with 130 / 143; validate's own codes (3 for
``--fail-on-change``, 4 for skipped logs) are in docs/reliability.md.
"""

from __future__ import annotations

import contextlib
import errno
import importlib
import os
import signal
import sys
import threading
from collections.abc import Iterator, Sequence
from types import FrameType

import click

from mapcheck import __version__
from mapcheck.errors import MapcheckError

# Each top-level command -> the modules under mapcheck.commands that define it; each module exposes COMMANDS (a list
# of click commands). A module is imported only when one of its commands is looked up (run, or listed by --help), so
# `mapcheck map info` does not import the grid, the model or the log readers. A new command needs a line here
# (tests/test_startup_imports.py checks that this table and the modules' COMMANDS agree).
_COMMAND_MODULES: dict[str, tuple[str, ...]] = {
    "map": ("mapcheck.commands.map_cmd",),
    "train": ("mapcheck.commands.model_cmd",),
    "dataset": ("mapcheck.commands.model_cmd",),
    "explain": ("mapcheck.commands.model_cmd",),
    "inspect": ("mapcheck.commands.inspect_cmd",),
    "grid": ("mapcheck.commands.grid_cmd",),
    "simulate": ("mapcheck.commands.simulate_cmd", "mapcheck.commands.simulate_drive"),
    "evaluate": ("mapcheck.commands.evaluate_cmd",),
    "validate": ("mapcheck.commands.validate_cmd",),
    "demo": ("mapcheck.commands.validate_cmd",),
    "store": ("mapcheck.commands.store_cmd",),
    "review": ("mapcheck.commands.review_cmd",),
}


class LazyGroup(click.Group):
    """A click group that imports a command's module only when that command is looked up."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        """The names of all commands, without importing their modules."""
        return sorted({*super().list_commands(ctx), *_COMMAND_MODULES})

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        """The command ``cmd_name``, importing (and registering) the modules that define it on first use."""
        if cmd_name not in self.commands and cmd_name in _COMMAND_MODULES:
            for name in _COMMAND_MODULES[cmd_name]:
                for command in importlib.import_module(name).COMMANDS:
                    self.add_command(command)
        return super().get_command(ctx, cmd_name)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="mapcheck")
@click.option("--debug", is_flag=True, help="Show tracebacks instead of one-line errors.")
@click.pass_context
def cli(ctx: click.Context, debug: bool) -> None:
    """Validate HD-map stop lines against drive logs and report what changed."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


@cli.group("config")
def config_group() -> None:
    """Show the configuration."""


@config_group.command("show")
@click.option("--config", "config_path", type=click.Path(dir_okay=False), help="A TOML file to overlay.")
def config_show(config_path: str | None) -> None:
    """Print the effective configuration as TOML (defaults, overlaid with --config)."""
    from mapcheck.config import Config

    click.echo(Config.load(config_path).to_toml(), nl=False)


def _debug_requested(args: Sequence[str]) -> bool:
    return "--debug" in args


class Interrupted(BaseException):
    """SIGINT or SIGTERM during ``main``; ``main`` returns 128 + ``signum`` (130, 143).

    It unwinds like KeyboardInterrupt (``finally`` and ``except BaseException`` clean up worker processes, staging
    folders and half-written reports) but is no KeyboardInterrupt subclass, so click passes it through instead of
    turning it into a plain Abort.
    """

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


@contextlib.contextmanager
def _signals_interrupt() -> Iterator[None]:
    """While in the block, SIGINT and SIGTERM raise Interrupted in the main thread; a second one exits at once."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    fired: list[int] = []
    pid = os.getpid()

    def handler(signum: int, frame: FrameType | None) -> None:
        if os.getpid() != pid:  # a forked child (log prefetch) inherited the handler: die of the signal as usual
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        if fired:  # again while cleaning up: stop now (worker processes end with their parent)
            os.write(2, b"mapcheck: error: interrupted again, stopped at once\n")
            os._exit(128 + signum)
        fired.append(signum)
        raise Interrupted(signum)

    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        if signal.getsignal(sig) is not signal.SIG_IGN:  # e.g. nohup or a background job: leave it ignored
            old[sig] = signal.signal(sig, handler)
    try:
        yield
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)


def _os_error_line(exc: OSError) -> str:
    """One line for an OSError: what happened, to which path, what to do."""
    path = exc.filename or "an output (the report under --out or the evidence store under --store)"
    if exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return f"no space left on device while writing {path}, free space or pass --out elsewhere"
    if exc.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        return f"{(exc.strerror or 'permission denied').lower()}: {path}, check its permissions or pass --out elsewhere"
    return f"{exc.strerror or exc}: {path}, check the path"


def main(argv: Sequence[str] | None = None) -> int:
    """Run the CLI; returns the exit code (also when click would call sys.exit)."""
    args = list(sys.argv[1:] if argv is None else argv)
    debug = _debug_requested(args)
    try:
        with _signals_interrupt():
            rv = cli.main(args=args, prog_name="mapcheck", standalone_mode=False)
        if isinstance(rv, int) and not isinstance(rv, bool):
            return rv  # click returns the code of a raised click.exceptions.Exit here
    except MapcheckError as exc:
        if debug:
            raise
        click.echo(f"mapcheck: error: {exc.message}", err=True)
        return exc.exit_code
    except Interrupted as exc:
        what = "terminated (SIGTERM)" if exc.signum == signal.SIGTERM else "interrupted"
        click.echo(f"mapcheck: error: {what}; the previous report is untouched, rerun to continue", err=True)
        return 128 + exc.signum
    except click.exceptions.Abort as exc:
        if isinstance(exc.__cause__, KeyboardInterrupt):
            click.echo("mapcheck: error: interrupted; the previous report is untouched, rerun to continue", err=True)
            return 130
        click.echo("mapcheck: error: aborted", err=True)
        return 1
    except click.ClickException as exc:
        if debug:
            raise
        click.echo(f"mapcheck: error: {exc.format_message()}", err=True)
        return 2
    except click.exceptions.Exit as exc:
        return int(exc.exit_code)
    except OSError as exc:
        if debug:
            raise
        click.echo(f"mapcheck: error: {_os_error_line(exc)}", err=True)
        return 1
    except KeyboardInterrupt:
        click.echo("mapcheck: error: interrupted; nothing half-written was left behind", err=True)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
