"""A saved model a robot can use (fit, predict, learn, merge), built on the experiment, and
its bundle format."""
