"""The design steps of the pipeline, one module each.

Each module has ``main(argv)`` (its command line: ``python -m workbench.pipeline.steps.NAME --help``)
and the function it calls with the step's configuration.  :mod:`workbench.pipeline.run` declares
which of them the pipeline runs, with their inputs, outputs and order.
"""
