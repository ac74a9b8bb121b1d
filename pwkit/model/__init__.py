"""pwkit.model (see DESIGN.md)."""
