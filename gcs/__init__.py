"""Ground station: missions, MAVLink link, flight engine, safety, records, plan, CLI, TUI."""
