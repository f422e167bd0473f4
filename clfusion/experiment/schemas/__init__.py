"""The JSON Schemas clfusion ships (package data): ``results.schema.json``, the current
version, and ``results.vN.schema.json`` for each earlier version N."""
