"""Data shipped with the package: model files, scenarios, the paper's tables, committed controller designs."""
