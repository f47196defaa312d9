"""Reviewing renders against references: image diff, its HTML report, bless and the reference manifests.
May import shading and pipeline.output; nothing upstream (it reads images on disk, not shots or scenes)."""
