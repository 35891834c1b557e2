"""Synthetic rock-slope sites with ground truth (``jointmap synth``).

``generate_site(scenario, n_points=, seed=, out_dir=)`` writes ``cloud.las``,
``truth/{points,facets,sets}.parquet`` and ``site.yaml``; :class:`SlopeModel` is the
reusable, ray-castable surface model (``SlopeModel.build(SCENARIOS[name], seed)``).
"""

from .generate import SiteInfo, generate_site
from .model import SlopeModel
from .scenarios import SCENARIOS, Scenario

__all__ = ["SCENARIOS", "Scenario", "SiteInfo", "SlopeModel", "generate_site"]
