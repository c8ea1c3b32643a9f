"""The vehicle link through MAVSDK 4 (the second backend)."""
