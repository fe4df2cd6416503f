"""The example planner of docs/benchmark.md runs as written: the block is cut out of the page, saved as a
plugin file and run by ``seeder-bench run``; its plans are scored by ground truth like any planner's."""

import json
import re
from pathlib import Path

import numpy as np
from bench_stores import write_store
from typer.testing import CliRunner

from benchmark.cli import app
from benchmark.results import DB_NAME, read_entries

DOC = Path(__file__).resolve().parents[1] / "docs" / "benchmark.md"


def example_code() -> str:
    """The first python block under the page's "An example planner" heading."""
    text = DOC.read_text()
    section = text[text.index("### An example planner"):]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def test_the_documented_example_planner_runs_as_a_plugin(tmp_path):
    plugin = tmp_path / "my_planner.py"
    plugin.write_text(example_code())
    store = write_store(str(tmp_path / "d.zarr"), ["tabletop", "cubby"], 2)
    out = tmp_path / "o"
    r = CliRunner().invoke(app, ["run", "--planner", f"{plugin}:make_planner", "--planner-arg", "n_waypoints=24",
                                 "--dataset", store, "--observation", "mesh", "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "4/4 succeeded" in r.output, r.output  # free lines near the neutral pose, a box out of the way
    (entry,) = read_entries(str(out / DB_NAME))
    assert entry["settings"]["planner_args"] == {"n_waypoints": 24}
    for row in entry["rows"]:
        assert row["n_waypoints"] == 24 and row["dt"] > 0
        phases = json.loads(row["phase_times"])
        assert set(phases) == {"perception", "ik"} and all(v >= 0 for v in phases.values())
        assert np.isclose(row["total_time"] - row["time"], phases["perception"])  # taken off the plan time
