"""pwkit.viz (see DESIGN.md)."""
