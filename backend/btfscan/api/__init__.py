"""The lab server: FastAPI app, REST routes under /api, the WebSocket of live events, keys and roles."""
