"""Training-data generation: robot, scenes, problems, the expert, ground truth and the dataset format."""


def package_version() -> str:
    """The installed ``seeder`` distribution's version (``"0+unknown"`` when it is not installed)."""
    from importlib import metadata

    try:
        return metadata.version("seeder")
    except metadata.PackageNotFoundError:
        return "0+unknown"
