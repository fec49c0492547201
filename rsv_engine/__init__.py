"""rsv-coverage engine."""
