"""Experiments: a simulated scenario, the system's pipeline and its metrics, run episode by episode.

This is the one layer that joins ``sim`` (truth) with ``pipelines`` (estimates) and ``eval``.
"""

from __future__ import annotations

from manipercept.experiments.base import Experiment


def registry() -> dict[str, Experiment]:
    """Scenario name -> experiment; imported lazily so the CLI starts fast."""
    from manipercept.experiments.conveyor_stereo import ConveyorStereoExperiment
    from manipercept.experiments.kitchen_fronts import KitchenFrontsExperiment
    from manipercept.experiments.pellet_bin import PelletBinExperiment
    from manipercept.experiments.rail_block import RailBlockExperiment
    from manipercept.experiments.tabletop import TabletopExperiment
    from manipercept.experiments.turntable_occlusion import TurntableOcclusionExperiment

    experiments: list[Experiment] = [
        TabletopExperiment(), RailBlockExperiment(), ConveyorStereoExperiment(), PelletBinExperiment(),
        KitchenFrontsExperiment(),
        TurntableOcclusionExperiment(),
    ]
    return {experiment.name: experiment for experiment in experiments}
