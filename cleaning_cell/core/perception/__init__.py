"""Perception (§VII): camera, localisation, stain segmentation, passes, C_p."""
