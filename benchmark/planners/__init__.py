"""Built-in planners, registered as entry points of group ``seeder.planners`` (see pyproject.toml)."""
