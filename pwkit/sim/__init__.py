"""pwkit.sim (see DESIGN.md)."""
