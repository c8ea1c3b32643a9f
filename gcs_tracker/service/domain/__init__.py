"""The service domain, no I/O.

Fix schema and gate, hover thrust, control grid, status schema, exit reasons.
"""
