"""ecoheat core: computation only (no sockets, no asyncio, no wall clock, no global state)."""

__version__ = "0.1.0"
