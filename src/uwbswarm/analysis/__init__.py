"""uwbswarm.analysis (see ARCHITECTURE.md)."""
