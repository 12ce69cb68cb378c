"""The frontends: HTTP, gRPC and the openpi-compatible WebSocket, each a thin layer that decodes,
calls the one `PolicyService` and encodes."""
