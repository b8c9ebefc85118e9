"""Drawing recorded episodes on matplotlib Axes (the paper's Fig. 16 style).

Axes show east (x, m) against north (y, m), so the picture reads like a map. Callers own
the figure; nothing here selects a backend or writes files.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from icsrl_mav.evaluate import Trajectory
from icsrl_mav.pipeline import expert_names
from icsrl_mav.scenario import ScenarioConfig
from icsrl_mav.world import OUTCOMES

OUTCOME_COLOURS = {"success": "tab:green", "shot_down": "tab:red", "out_of_area": "tab:purple", "timeout": "tab:gray"}


def draw_trajectory(
    ax: Any,
    trajectory: Trajectory,
    config: ScenarioConfig,
    *,
    title: str | None = None,
    circles: bool = True,
    legend: bool = False,
    duration_s: float | None = None,
) -> None:
    """Draw one episode: area, target zone, hostile patrol loops and tracks, detection and
    attack circles (around each hostile's final position), and the friendly's track.

    The target zone is drawn at its final position (solid) and, when it moved, at its first
    position (dashed). The friendly track starts in a dot and ends in a cross coloured by the
    outcome. ``duration_s`` is the episode's time in the title (a flight's mission time,
    :func:`~icsrl_mav.pipeline.mission_time_s`; default: the recorded steps times ``dt_s``).
    With ``legend``, the legend names every kind of mark drawn.
    """
    from matplotlib.patches import Circle, Polygon, Rectangle

    c = config
    ax.add_patch(Rectangle((0, 0), c.area_m, c.area_m, fill=False, edgecolor="black", linewidth=1.0))
    first_t, last_t = trajectory.target[0], trajectory.target[-1]
    if np.linalg.norm(first_t - last_t) > 1.0:
        ax.add_patch(
            Circle(
                (first_t[1], first_t[0]),
                c.success_radius_m,
                fill=False,
                edgecolor="tab:green",
                linestyle="--",
                label="target zone at the start",
            )
        )
    ax.add_patch(
        Circle(
            (last_t[1], last_t[0]),
            c.success_radius_m,
            facecolor="tab:green",
            alpha=0.15,
            edgecolor="tab:green",
            label=f"target zone ({c.success_radius_m:g} m)",
        )
    )
    ax.plot([last_t[1]], [last_t[0]], marker="*", color="tab:green", markersize=9, linestyle="none", label="target")

    # each kind of mark is labelled once, on the first hostile that has it (none: a log without them)
    first_loop = next((k for k, w in enumerate(trajectory.waypoints) if np.isfinite(w).all()), None)
    seen = np.isfinite(trajectory.hostiles[..., 0]).any(axis=0)
    first_seen = int(np.argmax(seen)) if seen.any() else None
    for k in range(trajectory.hostiles.shape[1]):
        first = k == first_seen
        loop = trajectory.waypoints[k][:, ::-1]  # (4, 2) as (east, north)
        if np.isfinite(loop).all():
            ax.add_patch(
                Polygon(
                    loop,
                    closed=True,
                    fill=False,
                    edgecolor="tab:orange",
                    linestyle=":",
                    linewidth=0.8,
                    label="patrol loop" if k == first_loop else None,
                )
            )
        track = trajectory.hostiles[:, k]
        ax.plot(track[:, 1], track[:, 0], color="tab:orange", linewidth=0.9, label="hostile track" if first else None)
        end = track[np.flatnonzero(np.isfinite(track[:, 0]))[-1]] if seen[k] else track[-1]  # a flight: last seen
        label = "hostile at the end" if first else None
        ax.plot([end[1]], [end[0]], marker="^", color="tab:orange", markersize=5, linestyle="none", label=label)
        if circles:
            _threat_circles(ax, end, c, first, "")

    f = trajectory.friendly
    outcome = OUTCOMES[trajectory.outcome]
    ax.plot(f[:, 1], f[:, 0], color="tab:blue", linewidth=1.4, label="friendly track")
    ax.plot([f[0, 1]], [f[0, 0]], marker="o", color="tab:blue", markersize=5, linestyle="none", label="start")
    colour = OUTCOME_COLOURS.get(outcome, "black")
    end_label = f"end ({outcome})"
    ax.plot([f[-1, 1]], [f[-1, 0]], marker="X", color=colour, markersize=8, linestyle="none", label=end_label)
    ax.set_xlim(0, c.area_m)
    ax.set_ylim(0, c.area_m)
    ax.set_aspect("equal")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    if duration_s is None:
        duration_s = (len(f) - 1) * c.dt_s
    ax.set_title(f"{title + ': ' if title else ''}{outcome}, {duration_s:.0f} s", fontsize=9)
    if legend:
        draw_legend(ax)


def _threat_circles(ax: Any, at: np.ndarray, config: ScenarioConfig, labelled: bool, where: str) -> None:
    """A hostile's detection ring and attack disc around ``at`` (``[north_m, east_m]``)."""
    from matplotlib.patches import Circle

    c = config
    ax.add_patch(
        Circle(
            (at[1], at[0]),
            c.detect_radius_m,
            fill=False,
            edgecolor="tab:orange",
            linewidth=0.6,
            label=f"detection radius ({c.detect_radius_m:g} m{where})" if labelled else None,
        )
    )
    ax.add_patch(
        Circle(
            (at[1], at[0]),
            c.attack_radius_m,
            facecolor="tab:red",
            alpha=0.12,
            linewidth=0,
            label=f"attack radius ({c.attack_radius_m:g} m{where})" if labelled else None,
        )
    )


def draw_legend(ax: Any, notes: Sequence[str] = (), fontsize: float = 7) -> None:
    """The legend of every labelled mark on ``ax``, then ``notes`` (marks not drawn, and why) as text
    entries, below the map so that it hides nothing."""
    from matplotlib.lines import Line2D

    handles, labels = ax.get_legend_handles_labels()
    for note in notes:
        handles.append(Line2D([], [], linestyle="none"))
        labels.append(note)
    ax.legend(
        handles,
        labels,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.12),
        ncol=2,
        fontsize=fontsize,
        frameon=False,
        handlelength=1.6,
    )


EXPERT_COLOURS = ("tab:blue", "tab:cyan", "tab:olive", "tab:pink", "tab:brown")


def draw_flight(
    ax: Any,
    trajectory: Trajectory,
    config: ScenarioConfig,
    *,
    experts: np.ndarray | None = None,
    exposed: np.ndarray | None = None,
    title: str | None = None,
    expert_names: Sequence[str] | None = None,
    duration_s: float | None = None,
) -> None:
    """Draw a flown mission (``icsrl demo``, ``icsrl replay``) in the style of :func:`draw_trajectory`.

    ``trajectory.hostiles`` may hold NaN where a hostile was not seen (its track then has gaps);
    detection and attack circles are drawn around each hostile's last *seen* position; a hostile
    never seen, and patrol loops that are not known (a log without the scenario's world), are named
    in the legend as not drawn. ``experts`` ``(T,)`` colours the friendly's track by the expert in
    control (-1: none); ``exposed`` ``(T,)`` rings the decision points inside some hostile's
    detection radius; ``expert_names`` labels expert ``e`` (the ensemble's names,
    :func:`expert_names`; else ``expert e``); ``duration_s``: the mission time in the title.
    """
    draw_trajectory(ax, trajectory, config, title=title, circles=False, duration_s=duration_s)
    c = config
    unseen: list[int] = []
    labelled = True
    for k in range(trajectory.hostiles.shape[1]):
        seen = np.flatnonzero(np.isfinite(trajectory.hostiles[:, k, 0]))
        if seen.size:
            _threat_circles(ax, trajectory.hostiles[seen[-1], k], c, labelled, ", at its last seen position")
            labelled = False
        else:
            unseen.append(k)
    f = trajectory.friendly
    if experts is not None and (experts >= 0).any():
        for e in np.unique(experts[experts >= 0]):
            at = experts == e
            colour = EXPERT_COLOURS[int(e) % len(EXPERT_COLOURS)]
            name = expert_names[int(e)] if expert_names and int(e) < len(expert_names) else f"expert {int(e)}"
            ax.scatter(f[at, 1], f[at, 0], s=5, color=colour, zorder=4, label=f"{name} in control")
    if exposed is not None and exposed.any():
        ax.scatter(
            f[exposed, 1],
            f[exposed, 0],
            s=40,
            marker="o",
            facecolors="none",
            edgecolors="tab:red",
            linewidths=0.4,
            zorder=2,
            label="exposed (inside a detection radius)",
        )
    notes = []
    if unseen:
        which = ", ".join(str(k) for k in unseen)
        notes.append(f"hostile{'s' if len(unseen) > 1 else ''} {which}: never seen, so not drawn")
    if not np.isfinite(trajectory.waypoints).all():
        notes.append("patrol loops: not in the log, not drawn")
    draw_legend(ax, notes)


def flight_from_records(
    records: list[Any], config: ScenarioConfig, outcome: int, waypoints: np.ndarray | None = None
) -> tuple[Trajectory, np.ndarray, np.ndarray]:
    """A :class:`Trajectory` (area frame, full scale), experts ``(T,)`` and exposed ``(T,)`` from
    the pipeline's decision records (``icsrl_mav.pipeline.DecisionRecord``, one per decision).

    Hostiles are NaN where they were not measured; ``waypoints`` (``(K, 4, 2)``, the patrol loops)
    are known only when the scenario world is (``--threats sim:SEED``, or a seeded demo).
    """
    k = config.n_hostiles
    friendly = np.array([r.x.pos_m[0] for r in records])
    target = np.array([r.x.target_m[0] for r in records])
    hostiles = np.array([np.where(r.x.hostile_valid[0][:, None], r.x.hostile_pos_m[0], np.nan) for r in records])
    experts = np.array([-1 if r.expert is None else r.expert for r in records])
    rel = hostiles - friendly[:, None, :]
    with np.errstate(invalid="ignore"):
        exposed = np.nan_to_num(np.hypot(rel[..., 0], rel[..., 1]), nan=np.inf).min(axis=1) < config.detect_radius_m
    loops = waypoints if waypoints is not None else np.full((k, 4, 2), np.nan)
    return Trajectory(friendly, hostiles, target, loops, outcome), experts, exposed


def draw_mission(
    ax: Any,
    records: list[Any],
    config: ScenarioConfig,
    outcome: str | None,
    waypoints: np.ndarray | None,
    *,
    title: str,
    duration_s: float | None,
) -> tuple[str, ...] | None:
    """Draw a flown mission from its decision records (``fly``, ``demo``, ``replay``): the track
    coloured by the expert in control, with ``outcome`` by name (``world.OUTCOMES``; anything else
    draws as running). Returns the expert names (:func:`expert_names`)."""
    code = OUTCOMES.index(outcome) if outcome in OUTCOMES else 0
    trajectory, experts, exposed = flight_from_records(records, config, code, waypoints)
    names = expert_names(records)
    draw_flight(
        ax, trajectory, config, experts=experts, exposed=exposed, title=title, expert_names=names, duration_s=duration_s
    )
    return names


def draw_track(ax: Any, track: list[tuple[float, float, float]], *, title: str | None = None) -> None:
    """Draw a flight with no scenario (a log without decisions): ``(t_s, north_m, east_m)`` in the
    log's local NED frame, start and end marked."""
    ax.set_aspect("equal")
    ax.set_xlabel("east (m, local)")
    ax.set_ylabel("north (m, local)")
    if not track:
        ax.set_title(f"{title + ': ' if title else ''}no position in the log", fontsize=9)
        return
    t, north, east = (np.array(v) for v in zip(*track, strict=True))
    ax.plot(east, north, color="tab:blue", linewidth=1.4, label="vehicle")
    ax.plot([east[0]], [north[0]], marker="o", color="tab:blue", markersize=5, linestyle="none", label="start")
    ax.plot([east[-1]], [north[-1]], marker="X", color="black", markersize=8, linestyle="none", label="end")
    ax.set_title(f"{title + ': ' if title else ''}{t[-1] - t[0]:.0f} s of vehicle time", fontsize=9)
    ax.legend(loc="lower right", fontsize=7)


def exposed_spans(t_s: np.ndarray, exposed: np.ndarray, step_s: float) -> list[tuple[float, float]]:
    """``(start, end)`` of each run of consecutive exposed decisions at times ``t_s``, a run ending
    one decision step (``step_s``) after its last exposed decision."""
    spans: list[tuple[float, float]] = []
    for i in np.flatnonzero(exposed):
        if spans and i > 0 and exposed[i - 1]:
            spans[-1] = (spans[-1][0], float(t_s[i]) + step_s)
        else:
            spans.append((float(t_s[i]), float(t_s[i]) + step_s))
    return spans


def draw_profile(
    ax_speed: Any,
    ax_altitude: Any,
    profile: Sequence[tuple[float, float, float]],
    *,
    t0_s: float,
    exposed_s: Sequence[tuple[float, float]] = (),
    decisions_s: tuple[float, float] | None = None,
) -> None:
    """Speed and altitude over time: ``profile`` is ``(t_s, speed_m_s, altitude_m)`` in vehicle time
    (horizontal ground speed, height above home), drawn against ``t_s - t0_s``. ``exposed_s``
    (vehicle-time spans inside a detection radius) are shaded red on both; ``decisions_s`` (the first
    and last decision's times) marks the mission flown by the method."""
    if not profile:
        ax_speed.set_title("no position in the log", fontsize=9)
        return
    t, speed, altitude = (np.array(v) for v in zip(*profile, strict=True))
    ax_speed.plot(t - t0_s, speed, color="tab:blue", linewidth=1.0, label="ground speed")
    ax_altitude.plot(t - t0_s, altitude, color="tab:brown", linewidth=1.0, label="altitude above home")
    for ax in (ax_speed, ax_altitude):
        labelled = ax is ax_speed  # one legend, on the speed panel: the marks are the same on both
        for k, (start, end) in enumerate(exposed_s):
            label = "exposed (inside a detection radius)" if labelled and k == 0 else None
            ax.axvspan(start - t0_s, end - t0_s, color="tab:red", alpha=0.2, linewidth=0, label=label)
        if decisions_s is not None:
            for k, at in enumerate(decisions_s):
                label = "first and last decision" if labelled and k == 0 else None
                ax.axvline(at - t0_s, color="gray", linestyle="--", linewidth=0.8, label=label)
        ax.grid(True, linewidth=0.3)
        ax.ticklabel_format(axis="y", useOffset=False)  # a steady cruise reads as its value, not +2.5e1
    # from zero, so that a steady value reads as steady; a log that starts in the air shows it
    ax_speed.set_ylim(0.0, max(1.0, 1.25 * float(speed.max())))
    ax_altitude.set_ylim(min(0.0, float(altitude.min())), max(1.0, 1.15 * float(altitude.max())))
    ax_speed.legend(loc="lower center", ncol=3, fontsize=7)
    ax_speed.set_ylabel("speed (m/s)")
    ax_altitude.set_ylabel("altitude (m)")
    ax_altitude.set_xlabel("vehicle time since the log's first position (s)")
    ax_speed.tick_params(labelbottom=False)


def draw_replay(fig: Any, result: Any, config: ScenarioConfig, *, title: str) -> tuple[Any, Any, Any]:
    """The picture of ``icsrl replay --plot`` on ``fig``, any log format
    (``icsrl_mav.link.replay.ReplayResult``): the map as :func:`draw_mission` draws a flown mission
    (``fly``, ``demo``), or :func:`draw_track` for a log without decisions, over the speed and
    altitude of the whole log against time (:func:`draw_profile`, exposures shaded). Returns the
    axes: map, speed, altitude."""
    grid = fig.add_gridspec(3, 1, height_ratios=(5.0, 1.0, 1.0))
    ax_map = fig.add_subplot(grid[0])
    ax_speed = fig.add_subplot(grid[1])
    ax_altitude = fig.add_subplot(grid[2], sharex=ax_speed)
    flight = result.flight
    exposed_s: list[tuple[float, float]] = []
    decisions_s = None
    if result.records:
        draw_mission(
            ax_map, result.records, config, result.outcome, result.waypoints, title=title,
            duration_s=result.mission_time_s,
        )  # fmt: skip
        t_s = np.array([r.t_s for r in result.records])
        exposed = flight_from_records(result.records, config, 0, result.waypoints)[2]
        exposed_s = exposed_spans(t_s, exposed, config.dt_s)
        decisions_s = (float(t_s[0]), float(t_s[-1]))
    else:
        draw_track(ax_map, flight.track, title=title)
    t0_s = flight.first_t_s if flight.first_t_s is not None else 0.0
    draw_profile(ax_speed, ax_altitude, flight.profile, t0_s=t0_s, exposed_s=exposed_s, decisions_s=decisions_s)
    return ax_map, ax_speed, ax_altitude
