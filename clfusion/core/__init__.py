"""The plugin core: hook specifications, the plugin registry, the strategy, modality and
benchmark interfaces, parameters, errors and the small utilities beneath everything (atomic
files, threads, devices). It names no plugin and imports nothing above it."""
