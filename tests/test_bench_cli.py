"""seeder-bench's command line: listing, and one-line errors with a non-zero exit on bad input."""

from typer.testing import CliRunner

from benchmark.cli import app

CLI = CliRunner()


def test_planners_lists_each_with_a_line():
    r = CLI.invoke(app, ["planners"])
    assert r.exit_code == 0
    lines = {ln.split()[0]: ln for ln in r.output.splitlines()}
    for name in ("linear", "optimizer", "bitstar", "expert"):
        assert f"benchmark.planners.classical:{name}" in lines[name]
    assert "cuRobo-N" in lines["optimizer"]


def test_bad_input_is_one_line_and_nonzero(tmp_path):
    cases = [
        (["run", "--planner", "nope", "--dataset", str(tmp_path), "--out", str(tmp_path / "o")], "unknown planner"),
        (["run", "--planner", "linear", "--dataset", str(tmp_path / "none.zarr"), "--out", str(tmp_path / "o")],
         "no dataset at"),
        (["run", "--planner", "linear", "--planner-arg", "oops", "--dataset", str(tmp_path), "--out",
          str(tmp_path / "o")], "expected key=value"),
        (["run", "--planner", "linear", "--observation", "lidar", "--dataset", str(tmp_path), "--out",
          str(tmp_path / "o")], "unknown observation"),
        (["score", "--trajectories", str(tmp_path / "x.npz"), "--dataset", str(tmp_path), "--out", str(tmp_path)],
         "trajectory file not found"),
        (["report", str(tmp_path), "--out", str(tmp_path / "r")], "no results.sqlite"),
    ]
    for args, message in cases:
        r = CLI.invoke(app, args)
        assert r.exit_code == 1, (args, r.output)
        assert message in r.output and len(r.output.strip().splitlines()) == 1, (args, r.output)


def test_report_never_overwrites_without_asking(tmp_path):
    (tmp_path / "report.md").write_text("old")
    r = CLI.invoke(app, ["report", str(tmp_path), "--out", str(tmp_path)])
    assert r.exit_code == 1 and "--overwrite" in r.output
    assert (tmp_path / "report.md").read_text() == "old"
