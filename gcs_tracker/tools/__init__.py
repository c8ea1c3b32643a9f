"""The tools: demo, replay, score, latency bench, embedded broker.

They are entry points: no library module imports them.
"""
