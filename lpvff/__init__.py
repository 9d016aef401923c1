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

from .dataio import Record, load_record  # noqa: E402
from .diagnosis import diagnose  # noqa: E402
from .estimator import KernelEstimator  # noqa: E402
from .identification import identify  # noqa: E402
from .model import FeedforwardModel, ModelSpec, load_model  # noqa: E402

__all__ = ["Record", "load_record", "KernelEstimator", "ModelSpec", "FeedforwardModel", "load_model",
           "identify", "diagnose", "__version__"]
