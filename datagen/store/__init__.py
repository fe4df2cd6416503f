"""The dataset store: the zarr schema with its writer and reader, the shard loader, splits, statistics and pictures."""
