"""The operator's page: Starlette and uvicorn serving the view snapshots (server-sent events).

``board`` keeps the newest snapshot and one bounded queue per page; ``server`` serves the
page, its modules (``static/``, plain JavaScript, no build step) and the event stream.
"""
