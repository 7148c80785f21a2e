"""The design pipeline: its steps (:mod:`workbench.pipeline.steps`), the declared graph they form and
its scheduler (:mod:`workbench.pipeline.graph`), the step cache (:mod:`workbench.pipeline.cache`),
the processes steps run in (:mod:`workbench.pipeline.launcher`), ``workbench report``
(:mod:`workbench.pipeline.run`) and ``workbench study`` (:mod:`workbench.pipeline.study`)."""
