"""pwkit.control (see DESIGN.md)."""
