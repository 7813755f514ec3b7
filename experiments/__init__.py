"""Experiments, figures and the ``t42`` command line (``experiments.cli``)."""
