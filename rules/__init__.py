"""Shipped clearance tables (YAML), loaded as package data."""
