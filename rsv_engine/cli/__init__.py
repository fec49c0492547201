"""The `rsv` command line."""
