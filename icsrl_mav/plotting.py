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

    for k in range(trajectory.hostiles.shape[1]):
        first = k == 0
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
                    label="patrol loop" if first else None,
                )
            )
        track = trajectory.hostiles[:, k]
        ax.plot(track[:, 1], track[:, 0], color="tab:orange", linewidth=0.9, label="hostile track" if first else None)
        end = track[-1]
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
