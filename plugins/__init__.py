"""Built-in modalities, installed as the package ``clfusion_modalities``.

Each module (``vision``, ``audio``, ``features``) defines one modality and answers the
``clfusion_modalities`` hook. They are registered through the ``clfusion.modalities`` entry-point
group exactly like a third-party plugin would be, so the core never imports them by name and a
user's own modality is loaded the same way.
"""
