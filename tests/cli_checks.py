"""`seeder-data` invoked in-process, as the CLI tests check it: success, or one `error:` line and exit 1."""

from typer.testing import CliRunner

from pipelines.cli import app

runner = CliRunner()


def ok(args: list[str]) -> str:
    """Run ``seeder-data args``; it must succeed. Returns its stdout."""
    res = runner.invoke(app, args)
    assert res.exit_code == 0, (args, res.output, res.stderr)
    return res.stdout


def fails(args: list[str], message: str) -> str:
    """Run ``seeder-data args``; it must exit 1 with one stderr line containing ``message``. Returns the line."""
    res = runner.invoke(app, args)
    lines = res.stderr.strip().splitlines()
    assert res.exit_code == 1 and len(lines) == 1 and message in lines[0], (args, res.stderr)
    return lines[0]
