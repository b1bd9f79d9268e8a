"""Perception: locates coloured objects in camera images and back-projects them to metric camera-frame (x, y)."""
