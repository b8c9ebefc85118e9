"""The flight pictures (``icsrl demo``'s demo.png, ``icsrl replay --plot``) name an ensemble's experts."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from icsrl_mav.methods import get_method
from icsrl_mav.pipeline import DecisionPipeline, MissionState, OwnState, PipelineConfig
from icsrl_mav.plotting import draw_flight, expert_names, flight_from_records
from icsrl_mav.scenario import get_scenario


def test_the_track_is_labelled_by_the_ensembles_expert_names() -> None:
    config = get_scenario("static")
    method = get_method("ics").build(config, 0, None)
    pipeline = DecisionPipeline(PipelineConfig(config, (1000.0, 1000.0)), method)
    pipeline.start(0.0)
    records = [
        pipeline.decide(
            float(t), OwnState(float(t), 20.0 * t, 0.0, 20.0, 0.0, 0.0), [], MissionState(6000.0, 5000.0, float(t), 0.0)
        )
        for t in range(5)
    ]
    names = expert_names(records)
    assert names == tuple(method.names) and len(names) == 3, names  # the shipped ensemble: nav, main, eva
    trajectory, experts, exposed = flight_from_records(records, config, 0)
    fig, ax = plt.subplots()
    draw_flight(ax, trajectory, config, experts=experts, exposed=exposed, expert_names=names)
    labels = ax.get_legend_handles_labels()[1]
    plt.close(fig)
    used = {names[e] for e in np.unique(experts)}
    assert used <= set(labels) and not any(label.startswith("expert ") for label in labels), labels


def test_methods_without_experts_have_no_names() -> None:
    config = get_scenario("static")
    pipeline = DecisionPipeline(PipelineConfig(config, (1000.0, 1000.0)), get_method("straight").build(config, 0, None))
    pipeline.start(0.0)
    record = pipeline.decide(0.0, OwnState(0.0, 0.0, 0.0, 20.0, 0.0, 0.0), [], MissionState(6000.0, 5000.0, 0.0, 0.0))
    assert expert_names([record]) is None
