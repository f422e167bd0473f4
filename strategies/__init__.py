"""Built-in strategies (installed as ``clfusion_strategies``), one per module, each registered
through the ``clfusion.strategies`` entry-point group like a third-party strategy."""
