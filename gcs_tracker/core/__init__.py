"""The pure numeric core: estimation, prediction, planning, model, MPC, rejection.

Nothing in this package performs I/O, reads a clock, logs configuration, or imports
asyncio, sockets, pydantic or matplotlib. Time enters as arguments; randomness enters
as a ``numpy.random.Generator``.
"""
