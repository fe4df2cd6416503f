"""Helpers at the process edge: the one CLI error line, quiet imports, thread caps, the YAML reader for user files."""
