"""rsv-coverage service."""
