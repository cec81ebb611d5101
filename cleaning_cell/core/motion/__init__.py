"""Collision model and free-space motion planning of the cell (§VI repositioning moves)."""
