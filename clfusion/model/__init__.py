"""A saved model a robot can use (fit, predict, learn, merge), built on the experiment and
written in the core's bundle format (:mod:`clfusion.core.bundle`)."""
