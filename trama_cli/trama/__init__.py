"""trama."""
