"""``--help`` on every command and subcommand of ``atdm-sitl`` (the click tree walked, not listed):
exit 0, a non-empty help text naming the command, no traceback. A command that fails to import or
whose options are malformed fails here first."""

from __future__ import annotations

import click
from click.testing import CliRunner

from atdm_sitl.cli import main


def _walk(group: click.Group, ctx: click.Context, prefix: tuple[str, ...]):
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        assert cmd is not None, f"{' '.join(prefix + (name,))}: listed but not found"
        path = prefix + (name,)
        yield path, cmd
        if isinstance(cmd, click.Group):
            yield from _walk(cmd, click.Context(cmd, info_name=name, parent=ctx), path)


def test_help_on_every_command():
    root = click.Context(main, info_name="atdm-sitl")
    paths = [()] + [p for p, _ in _walk(main, root, ())]
    assert len(paths) > 15  # the root, every command and the subcommands of the groups
    runner = CliRunner()
    for path in paths:
        result = runner.invoke(main, [*path, "--help"])
        where = "atdm-sitl " + " ".join(path)
        assert result.exit_code == 0, f"{where} --help: exit {result.exit_code}\n{result.output}"
        assert result.exception is None, where
        assert "Traceback" not in result.output, where
        assert "Usage:" in result.output, where
        body = result.output.split("Usage:", 1)[1].strip().splitlines()
        assert len(body) >= 2, f"{where} --help has no description or options"
        if path:
            assert path[-1] in result.output.splitlines()[0], where
