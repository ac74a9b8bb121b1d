"""pwkit.plan (see DESIGN.md)."""
