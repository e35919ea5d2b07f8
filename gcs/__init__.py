"""Ground station: missions, MAVLink link, offboard NMPC runner, safety, records, CLI, TUI."""
