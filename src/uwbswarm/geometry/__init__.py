"""uwbswarm.geometry (see ARCHITECTURE.md)."""
