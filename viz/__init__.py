"""Rerun recordings and plots. Only this package imports rerun or matplotlib, lazily."""
