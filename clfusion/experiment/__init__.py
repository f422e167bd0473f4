"""The experiment, built on the plugin core: data loading, pre-training protocol and
extraction, the stream, the run loop, evaluation and metrics, semi-supervised protocols,
results, checkpoints and provenance."""
