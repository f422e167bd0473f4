"""Built-in benchmarks of clfusion, installed as the package ``clfusion_benchmarks``.

Each module is an entry point of the ``clfusion.benchmarks`` group and answers the
``clfusion_benchmarks`` hook, exactly as a third-party benchmark package would: ``av_digits``
(the embedded real default, vendored under ``data/av_digits``) and ``folder`` (bring your own
data through ``--data``).
"""
