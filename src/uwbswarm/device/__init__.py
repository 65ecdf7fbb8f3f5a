"""uwbswarm.device (see ARCHITECTURE.md)."""
