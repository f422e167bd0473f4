"""What only strategies use: Gaussian prototypes and their shrinkage, the fused-feature
networks and end-to-end fine-tuning. Not a plugin: no entry point names these modules."""
