"""Foundations every stage uses: the error hierarchy, input validation, atomic output, shipped data."""
