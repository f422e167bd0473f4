"""Built-in loggers (installed as ``clfusion_loggers``): one per module, chosen with
``clfusion bench --logger``; the per-experience CSV is always on."""
