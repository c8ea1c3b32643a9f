"""Adapters of the ports, one package per technology.

mqtt, mavlink, mavsdk, fake (in memory), and aio (the asyncio helpers they share).
"""
