"""The real-time service in layers.

domain/ (pure), ports.py (Protocols), adapters/ (by technology), app/ (the tasks).
"""
