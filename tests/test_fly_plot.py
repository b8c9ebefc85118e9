"""The flight pictures (``icsrl demo``'s demo.png, ``icsrl replay --plot``) name an ensemble's experts."""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from icsrl_mav.methods import get_method
from icsrl_mav.pipeline import DecisionPipeline, MissionState, OwnState, PipelineConfig, expert_names
from icsrl_mav.plotting import draw_flight, flight_from_records
from icsrl_mav.scenario import get_scenario


def ics_records(n: int) -> tuple[Any, Any, list[Any]]:
    """The shipped ICS-RL ensemble's decision records for ``n`` steps of a straight flight north."""
    config = get_scenario("static")
    method = get_method("ics").build(config, 0, None)
    pipeline = DecisionPipeline(PipelineConfig(config, (1000.0, 1000.0)), method)
    pipeline.start(0.0)
    records = [
        pipeline.decide(
            float(t), OwnState(float(t), 20.0 * t, 0.0, 20.0, 0.0, 0.0), [], MissionState(6000.0, 5000.0, float(t), 0.0)
        )
        for t in range(n)
    ]
    return config, method, records


def test_the_track_is_labelled_by_the_ensembles_expert_names() -> None:
    config, method, records = ics_records(5)
    names = expert_names(records)
    assert names == tuple(method.names) and len(names) == 3, names  # the shipped ensemble: nav, main, eva
    trajectory, experts, exposed = flight_from_records(records, config, 0)
    fig, ax = plt.subplots()
    draw_flight(ax, trajectory, config, experts=experts, exposed=exposed, expert_names=names)
    labels = ax.get_legend_handles_labels()[1]
    plt.close(fig)
    used = {f"{names[e]} in control" for e in np.unique(experts)}
    assert used <= set(labels) and not any(label.startswith("expert ") for label in labels), labels


def test_methods_without_experts_have_no_names() -> None:
    config = get_scenario("static")
    pipeline = DecisionPipeline(PipelineConfig(config, (1000.0, 1000.0)), get_method("straight").build(config, 0, None))
    pipeline.start(0.0)
    record = pipeline.decide(0.0, OwnState(0.0, 0.0, 0.0, 20.0, 0.0, 0.0), [], MissionState(6000.0, 5000.0, 0.0, 0.0))
    assert expert_names([record]) is None


def _flight(config, n_steps: int = 6):  # type: ignore[no-untyped-def]
    """A synthetic flown mission: hostile 0 seen all along, hostile 1 never, patrol loops unknown."""
    from icsrl_mav.evaluate import Trajectory

    k = config.n_hostiles
    t = np.arange(n_steps, dtype=float)
    friendly = np.stack([1000.0 + 100.0 * t, 1000.0 + 0.0 * t], axis=1)
    hostiles = np.full((n_steps, k, 2), np.nan)
    hostiles[:, 0] = [2000.0, 1500.0]
    target = np.tile([6000.0, 5000.0], (n_steps, 1))
    return Trajectory(friendly, hostiles, target, np.full((k, 4, 2), np.nan), 1)


def test_a_flight_picture_names_every_mark_and_the_hostiles_it_could_not_draw() -> None:
    config = get_scenario("static")
    trajectory = _flight(config)
    exposed = np.array([False, False, True, True, False, False])
    fig, ax = plt.subplots()
    draw_flight(ax, trajectory, config, experts=np.array([0, 0, 1, 1, 2, 2]), exposed=exposed, duration_s=303.4)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    title = ax.get_title()
    plt.close(fig)
    for mark in (
        f"target zone ({config.success_radius_m:g} m)",
        "target",
        "hostile track",
        "friendly track",
        "start",
        "end (success)",
        "exposed (inside a detection radius)",
        "expert 0 in control",
    ):
        assert mark in texts, (mark, texts)
    assert any(t.startswith(f"detection radius ({config.detect_radius_m:g} m") for t in texts), texts
    assert any(t.startswith(f"attack radius ({config.attack_radius_m:g} m") for t in texts), texts
    hidden = ", ".join(str(k) for k in range(1, config.n_hostiles))
    assert f"hostiles {hidden}: never seen, so not drawn" in texts, texts
    assert "patrol loops: not in the log, not drawn" in texts, texts
    assert title.endswith("success, 303 s"), title  # the mission time given, not the 5 recorded steps


def test_an_episode_picture_names_its_patrol_loops() -> None:
    from icsrl_mav.plotting import draw_trajectory

    config = get_scenario("static")
    trajectory = _flight(config)
    trajectory.hostiles[:] = [2000.0, 1500.0]
    trajectory.waypoints[:] = [[1000.0, 1000.0], [1000.0, 2000.0], [2000.0, 2000.0], [2000.0, 1000.0]]
    fig, ax = plt.subplots()
    draw_trajectory(ax, trajectory, config, legend=True)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    title = ax.get_title()
    plt.close(fig)
    assert {"patrol loop", "hostile at the end"} <= set(texts), texts
    assert not any("never seen" in t or "not drawn" in t for t in texts), texts
    assert title.endswith(f"{5 * config.dt_s:.0f} s"), title  # an episode: its steps times dt


def test_the_mission_time_is_the_scenario_clock_else_the_decisions_span() -> None:
    from icsrl_mav.pipeline import mission_time_s

    config = get_scenario("static")
    pipeline = DecisionPipeline(PipelineConfig(config, (1000.0, 1000.0)), get_method("straight").build(config, 0, None))
    pipeline.start(10.0)
    records = [
        pipeline.decide(t, OwnState(t, 0.0, 0.0, 20.0, 0.0, 0.0), [], MissionState(6000.0, 5000.0, t - 10.0, 0.0))
        for t in (10.0, 11.0, 12.0, 14.0)
    ]
    assert mission_time_s(records, 5.5) == 5.5
    assert mission_time_s(records, None) == 4.0
    assert mission_time_s([], None) == 0.0


def test_expert_usage_is_counted_by_the_experts_names() -> None:
    from icsrl_mav.pipeline import format_expert_usage, summarise_experts

    _, method, records = ics_records(4)
    usage = summarise_experts(records)
    assert list(usage) == ["nav", "main", "eva"], usage  # every expert, in the ensemble's order
    assert sum(usage.values()) == 4
    assert usage[method.names[records[0].expert]] >= 1
    assert format_expert_usage(usage) == " / ".join(f"{n} {usage[n]}" for n in usage) + " decisions"
    assert summarise_experts([]) == {} and format_expert_usage({}) == "none"


def test_exposed_runs_become_time_spans_one_decision_step_long_past_their_last() -> None:
    from icsrl_mav.plotting import exposed_spans

    t = np.array([10.0, 11.0, 12.0, 13.0, 14.0, 15.0])
    assert exposed_spans(t, np.array([False, True, True, False, True, False]), 1.0) == [(11.0, 13.0), (14.0, 15.0)]
    assert exposed_spans(t, np.array([True, False, False, False, False, True]), 0.5) == [(10.0, 10.5), (15.0, 15.5)]
    assert exposed_spans(t, np.zeros(6, dtype=bool), 1.0) == []


def test_a_hostile_is_marked_where_last_seen_and_unseen_ones_get_no_legend_entry() -> None:
    config = get_scenario("static")
    trajectory = _flight(config)
    trajectory.hostiles[:, 0] = np.nan
    trajectory.hostiles[1:3, 2] = [[3000.0, 2500.0], [3100.0, 2600.0]]  # hostile 2 seen twice, then lost
    fig, ax = plt.subplots()
    draw_flight(ax, trajectory, config)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    end = [line for line in ax.get_lines() if line.get_label() == "hostile at the end"]
    plt.close(fig)
    assert len(end) == 1 and (end[0].get_xdata()[0], end[0].get_ydata()[0]) == (2600.0, 3100.0)  # east, north
    assert texts.count("hostile track") == 1, texts
    hidden = ", ".join(str(k) for k in range(config.n_hostiles) if k != 2)
    assert f"hostiles {hidden}: never seen, so not drawn" in texts, texts

    trajectory.hostiles[:] = np.nan  # none seen: no hostile marks in the legend at all
    fig, ax = plt.subplots()
    draw_flight(ax, trajectory, config)
    texts = [t.get_text() for t in ax.get_legend().get_texts()]
    plt.close(fig)
    assert not {"hostile track", "hostile at the end"} & set(texts), texts


def test_the_drawn_speed_and_altitude_stay_paired_with_the_track_when_a_long_flight_is_thinned(
    monkeypatch: Any,
) -> None:
    from icsrl_mav.link import replay

    monkeypatch.setattr(replay, "MAX_TRACK_POINTS", 8)
    flight = replay.FlightMetrics()
    for i in range(40):  # 20 s at 2 m/s north, climbing 1 m/s: a point every TRACK_EVERY_S, then fewer
        t = i * replay.TRACK_EVERY_S
        flight.add(OwnState(t, 2.0 * t, 0.0, 2.0, 0.0, 0.0), -t)
    assert 4 <= len(flight.track) <= 8 and len(flight.profile) == len(flight.track)
    for (t, north, _), (t2, speed, altitude) in zip(flight.track, flight.profile, strict=True):
        assert t2 == t and speed == 2.0 and altitude == t and north == 2.0 * t
