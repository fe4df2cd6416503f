"""seeder-bench: planner protocol and registry, built-in planners, ground-truth scoring, runner, report."""
