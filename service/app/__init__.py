"""The use-cases: what the service does, independent of HTTP (store, transfer, knowledge, export)."""
