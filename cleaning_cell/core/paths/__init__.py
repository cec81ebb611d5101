"""Passes and paths (§VI, §VIII): pass sets, raster, joint paths, oscillation."""
