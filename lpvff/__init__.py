"""lpvff: kernel-based identification of LPV feedforward for motion systems.

A reproduction of van Haren, Blanken & Oomen (IFAC 2023) and what goes beyond it.  The public
names, layer by layer (imports run downward only; ``tests/test_layers.py`` checks it):

data and systems   :class:`Record`, :func:`load_record` (``lpvff.dataio``); the paper's plant,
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

_PUBLIC = {"Record": "dataio", "load_record": "dataio", "KernelEstimator": "estimator",
           "ModelSpec": "model", "FeedforwardModel": "model", "load_model": "model",
           "identify": "identification", "diagnose": "diagnosis"}
__all__ = [*_PUBLIC, "__version__"]


def __getattr__(name):
    """The public names, imported on first use (``import lpvff.signals`` stays cheap)."""
    if name in _PUBLIC:
        import importlib

        return getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__), name)
    raise AttributeError(f"module 'lpvff' has no attribute {name!r}")
