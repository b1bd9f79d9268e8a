"""Perception: finds the target object in camera images (a colour blob or a CNN) and back-projects it to metric camera-frame (x, y)."""
