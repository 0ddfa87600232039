"""Everything that knows the paper (Bachhuber et al.): its setups, data, pipeline, report and figures.

``setups``: one table of per-setup constants; ``datasets``: the committed data
(``data/``); ``reproduce``: the notebooks' pipeline; ``report``: the README's
generated blocks; ``artefacts``: the file names of every result; ``calibration``:
the twin's calibration checks; ``realdata``: a real measured PAM recording;
``paths``: repository paths. The library proper never imports this package.
"""

from . import setups
from .artefacts import ARTEFACTS, artefact, artefact_path
from .reproduce import notebook_setup

__all__ = ["setups", "ARTEFACTS", "artefact", "artefact_path", "notebook_setup"]
