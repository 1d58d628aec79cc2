"""ecoheat server: the running system (runtime loop, I/O adapters, FastAPI, CLI)."""
