"""The asyncio daemon around the control law."""
