"""seeder-bench's command line: listing, and one-line errors with a non-zero exit on bad input."""

from typer.testing import CliRunner

from benchmark.cli import app

CLI = CliRunner()


def test_planners_lists_each_with_a_line():
    r = CLI.invoke(app, ["planners"])
    assert r.exit_code == 0
    out = r.output.splitlines()
    lines = {ln.split()[0]: ln for ln in out if not ln.startswith(" ")}
    for name in ("linear", "optimizer", "bitstar", "expert"):
        assert f"benchmark.planners.classical:{name}" in lines[name]
    assert "cuRobo-N" in lines["optimizer"]
    # under each, its arguments with their defaults, followed through to the class (and ExpertConfig)
    args = {name: out[out.index(lines[name]) + 1].strip() for name in ("linear", "optimizer", "bitstar")}
    assert args["linear"] == "n_waypoints=32, ik_starts=32, ik_solutions=8, voxel=None, occlusion=True"
    assert args["bitstar"] == "time_limit=5.0, ik_starts=32, ik_solutions=8, voxel=None, occlusion=True"
    assert args["optimizer"].startswith("attempts=1, voxel=None, time_limit=None, occlusion=True, n_seeds=12,")


def test_bad_input_is_one_line_and_nonzero(tmp_path):
    cases = [
        (["run", "--planner", "nope", "--dataset", str(tmp_path), "--out", str(tmp_path / "o")], "unknown planner"),
        (["run", "--planner", "linear", "--dataset", str(tmp_path / "none.zarr"), "--out", str(tmp_path / "o")],
         "no dataset at"),
        (["run", "--planner", "linear", "--planner-arg", "oops", "--dataset", str(tmp_path), "--out",
          str(tmp_path / "o")], "expected key=value"),
        (["run", "--planner", "linear", "--observation", "lidar", "--dataset", str(tmp_path), "--out",
          str(tmp_path / "o")], "unknown observation"),
        (["run", "--planner", "linear", "--planner-arg", "n_waypoint=16", "--dataset", str(tmp_path), "--out",
          str(tmp_path / "o")], "planner 'linear' takes no argument 'n_waypoint'; its arguments: n_waypoints,"),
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
