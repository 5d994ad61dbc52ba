"""Rerun recordings. Only this package imports rerun (lazily: training never needs it)."""
