"""Scoring a run: the metric d(s) (``metric``), the similarity fit it minimises over
(``similarity``), the discrete Fréchet distance and its compiled kernels (``frechet``,
``frechet_kernels``), the figures (``plots``), the kernels compiled ahead (``warm``) and
the command line ``python -m recorder.evaluate`` (``cli``)."""
