"""The on-disk format: the JSON sidecar beside each EXR pair, its schemas,
and the EXR header attributes."""
