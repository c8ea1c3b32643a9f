"""MAVLink 2 over UDP with pymavlink (PX4 conventions)."""
