"""Entry point of the ``optlib`` command.

Every module in this package (other than ``main`` and ``_``-prefixed helpers) defines
``register(group)``, which adds its commands. A new command group is therefore one new file here.
"""

from __future__ import annotations

import importlib
import os
import pkgutil
import sys
from collections.abc import Sequence

import click

from optlib.core.errors import InvalidInputError, OptlibError


class _Cli(click.Group):
    """The top group: a reader that closed the pipe (``optlib ls | head``) ends the command
    with status 0, as it does ``cat``; click would turn it into ``sys.exit(1)``."""

    def make_context(self, *args, **kwargs) -> click.Context:  # `optlib --help | head -1`
        try:
            return super().make_context(*args, **kwargs)
        except BrokenPipeError:
            _quiet_stdout()
            raise click.exceptions.Exit(0) from None

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except BrokenPipeError:
            _quiet_stdout()
            raise click.exceptions.Exit(0) from None


def _quiet_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's last flush does not fail again."""
    try:
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # not a file (a test's captured stream)
        return
    null = os.open(os.devnull, os.O_WRONLY)
    os.dup2(null, fd)
    os.close(null)


@click.group(cls=_Cli, context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(package_name="optlib")
@click.option(
    "--db",
    "db",
    default=None,
    metavar="PATH",
    help="Library file of every command that reads or writes one (same as $OPTLIB_DB; a "
    "subcommand's own --db wins); envs, bench, experiment and index scale/continual use none.",
)
@click.pass_context
def cli(ctx: click.Context, db: str | None) -> None:
    """optlib: a continually growing library of options for hierarchical RL."""
    # Subcommands resolve their library through optlib.cli._common.db_path, which reads it.
    ctx.obj = {"db": db}


def _register_all() -> None:
    import optlib.cli as pkg

    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_") or info.name == "main":
            continue
        module = importlib.import_module(f"optlib.cli.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(cli)


_register_all()


_LONGEST_WORD = 240
"""A longer word of an error line (a bad value given in full: 5,000 characters of --task) is
shown by its ends and its length."""


def _short(word: str) -> str:
    if len(word) <= _LONGEST_WORD:
        return word
    return f"{word[:100]}...({len(word) - 200:,} more characters)...{word[-100:]}"


def _error(message: object) -> None:
    """One line on stderr: ``optlib: error: ...`` (control characters escaped, never a second
    line, an overlong word cut to its ends)."""
    from optlib.cli._common import safe_text

    text = " ".join(_short(w) for w in str(message).split())
    click.echo(f"optlib: error: {safe_text(text)}", err=True)


def _check_arguments(argv: Sequence[str]) -> None:
    """Refuse an argument that is not UTF-8 text: bytes the shell passed that no encoding
    reads (Python keeps them as lone surrogates, which SQLite and JSON cannot store)."""
    for arg in argv:
        try:
            str(arg).encode("utf-8")
        except UnicodeEncodeError:
            shown = str(arg).encode("utf-8", "backslashreplace").decode("ascii")
            raise InvalidInputError(f"argument '{shown[:60]}' is not UTF-8 text") from None


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; an :class:`OptlibError` becomes one line on stderr and exit status 2.

    So do click's usage errors (a bad option or value: one line naming the command's --help,
    not click's four-line usage text), an SQLite error that escaped the library (a damaged
    file: one line pointing to ``optlib check``), an OS error (a full disk) and a number out of
    range.
    """
    import sqlite3

    from optlib.core.threads import single_threaded

    try:
        _check_arguments(sys.argv[1:] if argv is None else argv)
        # one thread: the loop's products are small, and a fixed count keeps a seed's figures
        # the same whatever the machine's cores and load (core.threads)
        with single_threaded():
            cli.main(args=argv, prog_name="optlib", standalone_mode=False)
    except OptlibError as exc:
        _error(exc)
        return exc.exit_code
    except click.exceptions.Abort:  # Ctrl-C (click's KeyboardInterrupt): 128 + SIGINT, as shells
        click.echo("optlib: aborted", err=True)
        return 130
    except click.exceptions.NoArgsIsHelpError as exc:  # `optlib` alone: the help text
        exc.show()
        return exc.exit_code
    except click.UsageError as exc:
        where = exc.ctx.command_path if exc.ctx is not None else "optlib"
        _error(f"{exc.format_message().rstrip('.')} (see `{where} --help`)")
        return 2
    except click.ClickException as exc:
        _error(exc.format_message())
        return exc.exit_code
    except click.exceptions.Exit as exc:
        return exc.exit_code
    except BrokenPipeError:  # raised outside a command (the help text, the version)
        _quiet_stdout()
        return 0
    except sqlite3.Error as exc:
        _error(f"the library file could not be read or written ({exc}): run `optlib check`")
        return 2
    except OSError as exc:
        what = f": {exc.filename}" if exc.filename else ""
        _error(f"{exc.strerror or exc}{what}")
        return 2
    except OverflowError as exc:
        _error(f"a number is out of range ({exc})")
        return 2
    except Exception as exc:
        from optlib.envs.guard import plugin_origin

        line = plugin_origin(exc)  # a plugin's env failing mid-run is its author's to read
        if line is None:
            raise
        _error(line)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
