"""Rendering of the report: Markdown tables and figures read from the JSON the pipeline steps wrote."""
