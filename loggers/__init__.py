"""Built-in loggers (installed as ``clfusion_loggers``): one per module, chosen with
``clfusion bench --logger``; the per-experience CSV is always on. ``seed_runs`` holds what they
share (each seed's open run) and is no logger."""
