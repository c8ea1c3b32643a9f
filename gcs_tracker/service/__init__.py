"""The real-time service: MQTT intake, vehicle links, settings and wiring (asyncio)."""
