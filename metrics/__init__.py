"""Built-in metric plugins of the evaluator (entry-point group ``clfusion.metrics``),
installed as ``clfusion_metrics``: one metric per module, registered exactly as a third
party's (``docs/plugins.md``, "Metrics")."""
