"""Reproducing the paper's experiments (docs/methods.md#the-start): ``deploy/reproduce_paper.py``.

``experiments`` names the settings, ``runner`` runs and scores them over the machine's
cores, ``figures`` draws them and ``report`` writes ``report/README.md``.
"""


class PaperError(Exception):
    """A bad option or an experiment that could not be run or scored."""
