"""Configuration: settings (pydantic-settings over TOML, environment and flags).

Also the ``run`` subcommand and ``check-config``.
"""
