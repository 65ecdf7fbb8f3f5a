"""uwbswarm.ranging (see ARCHITECTURE.md)."""
