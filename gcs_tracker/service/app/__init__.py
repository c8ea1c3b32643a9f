"""The application: one module per task of the TaskGroup.

Also the shared state and the typed boundary to the core (tracker_worker).
"""
