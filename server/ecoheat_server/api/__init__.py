"""HTTP and websocket routes: one ``APIRouter`` per file."""
