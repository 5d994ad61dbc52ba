"""Task definitions, one domain per module."""
