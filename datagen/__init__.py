"""Training-data generation: robot, scenes, problems, the expert, ground truth and the dataset format."""

import functools


@functools.lru_cache(maxsize=1)
def package_version() -> str:
    """The installed ``seeder`` distribution's version (``"0+unknown"`` when it is not installed); read once
    per process, since reading the metadata takes milliseconds and fingerprints ask for it per batch."""
    from importlib import metadata

    try:
        return metadata.version("seeder")
    except metadata.PackageNotFoundError:
        return "0+unknown"
