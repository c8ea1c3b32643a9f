"""asyncio helpers the adapters share: cancellation-safe waits and the link change signal."""
