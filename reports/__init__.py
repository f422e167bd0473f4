"""Built-in figures of ``clfusion report`` (installed as ``clfusion_reports``), one per module,
each registered through the ``clfusion.reports`` entry-point group like a third-party figure."""
