"""clfusion-ncm: a nearest-class-mean strategy (:mod:`clfusion_ncm.strategy`) and a summary
logger (:mod:`clfusion_ncm.summary`) for clfusion."""
