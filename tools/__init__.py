"""Build-time tools of the repository (not part of the services or their images)."""
