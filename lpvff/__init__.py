"""lpvff: kernel-based identification of LPV feedforward for motion systems.

A reproduction of van Haren, Blanken & Oomen (IFAC 2023) and what goes beyond it.  The public
names, layer by layer (imports run downward only; ``tests/test_layers.py`` checks it):

data and systems   :class:`Record`, :func:`load_record` (``lpvff.data.io``); the paper's plant,
                   controller, trajectories and closed-loop simulator (``plant``, ``controller``,
                   ``trajectory``, ``simulation``); ``signals`` (integrals, derivatives, filters,
                   noise level)
Gaussian processes :class:`KernelEstimator` (``estimator``: eq. 16, exact and reduced-rank
                   solvers, marginal likelihood), ``kernels``, ``basis``, ``functions``
model              :class:`ModelSpec`, :class:`FeedforwardModel`, :func:`load_model` (``model``);
                   :func:`identify` (``identification``: raw, low-pass, increments), ``iv``
diagnosis          :func:`diagnose` (``diagnosis``: effects the model lacks, by evidence)
studies            ``benchmark`` (Section 5), ``noise_study``, ``analysis`` and ``plotting`` (book)
command line       ``cli`` (``python -m lpvff``)
"""

__version__ = "0.2.0"

_PUBLIC = {"Record": "data.io", "load_record": "data.io", "KernelEstimator": "gp.estimator",
           "ModelSpec": "model.spec", "FeedforwardModel": "model.spec", "load_model": "model.spec",
           "identify": "identification.identify", "diagnose": "diagnosis.search"}
__all__ = [*_PUBLIC, "__version__"]


def __getattr__(name):
    """The public names, imported on first use (``import lpvff.signals`` stays cheap)."""
    if name in _PUBLIC:
        import importlib

        return getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
    raise AttributeError(f"module 'lpvff' has no attribute {name!r}")
