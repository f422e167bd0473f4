"""The JSON Schemas clfusion ships (package data): ``results.schema.json``."""
