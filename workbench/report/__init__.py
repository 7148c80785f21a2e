"""The full report: pipeline, Markdown and figures, step cache."""
