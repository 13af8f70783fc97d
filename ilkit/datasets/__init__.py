"""Dataset schema, interrupt-safe writer, inspection and hub publishing."""
