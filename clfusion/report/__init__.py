"""Reports of saved results: figures (plugins of ``clfusion.reports``) and report.md."""
