"""The report of a flight: figures a person looks at, and a summary JSON a script reads.

- `correlation_over_time.png`: Pearson r of the estimates (raw and low-pass filtered) vs
  ground truth over a sliding window, with the vision switch marked (the paper's Fig. 4).
- `estimates_vs_truth.png`: estimated and true distance over the whole flight and over its
  last minute (Fig. 3).
- `trajectory.png`: the flight path before and after the switch (Fig. 6): the room's walls
  and furniture (when the log or the caller knows them), start and end, direction arrows,
  near collisions and the simulator's wall and obstacle contacts.
- `summary.json`: final correlation, near collisions per minute before and after the switch,
  training samples, what the log held, and which of the simulator's troubles were on
  (`troubles`: the names and the simulator values they set; none is an empty list).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from delfly_sim_bridge.sim.obstacles import Box, Obstacle, describe
from delfly_ssl_learner.core.evaluation import correlation_over_time, pearson

from delfly_bringup.experiments.flight_log import FlightLog, truth_at

PAPER_BAND = (0.6, 0.7)  # correlation after 600 s in the paper's simulations
FLOWN_OVER_BELOW_M = 1.0  # boxes lower than the camera's default height are drawn hatched


def correlation_limits(curves: list[np.ndarray], margin: float = 0.05) -> tuple[float, float]:
    """y range of correlation plots: from -0.2, or the data's minimum when lower, to 1 (a
    range of -1..1 spent half the plot on r < 0 that most flights never reach); nothing
    of the data is cut off."""
    values = np.concatenate([c[np.isfinite(c)] for c in curves] + [np.array([0.0])])
    low = min(-0.2, float(values.min()) - margin)
    return max(-1.05, low), 1.0 + margin / 2


def mean_absolute_error(estimates: np.ndarray, truth: np.ndarray) -> float | None:
    """Mean |estimate - truth| in metres over the finite pairs (None without one): beside r,
    which says whether near reads near, how near."""
    estimates, truth = np.asarray(estimates, dtype=float), np.asarray(truth, dtype=float)
    if estimates.shape != truth.shape:
        return None
    finite = np.isfinite(estimates) & np.isfinite(truth)
    return float(np.mean(np.abs(estimates[finite] - truth[finite]))) if finite.any() else None


def spread(values: np.ndarray) -> float | None:
    """The standard deviation of the finite values (m), None with fewer than two."""
    finite = np.asarray(values, dtype=float)
    finite = finite[np.isfinite(finite)]
    return float(finite.std()) if finite.size >= 2 else None


def switch_note(summary: dict[str, Any]) -> str | None:
    """One line on why r falls after the vision switch when it does: avoiding walls, the
    vehicle sees a narrower range of distances, and r, which measures how well the estimates
    follow the truth's variation, falls with that variation even when the error in metres
    does not grow."""
    before, after = (
        summary.get('correlation_before_switch'),
        summary.get('correlation_after_switch'),
    )
    spread_before = summary.get('truth_spread_before_switch_m')
    spread_after = summary.get('truth_spread_after_switch_m')
    if before is None or after is None or spread_before is None or spread_after is None:
        return None
    if after >= before:
        return None
    error_before = summary.get('mean_absolute_error_before_switch_m')
    error_after = summary.get('mean_absolute_error_after_switch_m')
    errors = (
        f', while the mean error went from {error_before:.2f} to {error_after:.2f} m'
        if error_before is not None and error_after is not None
        else ''
    )
    return (
        f'r fell from {before:.2f} to {after:.2f} after the switch: avoiding the walls, the '
        f'vehicle saw a narrower range of distances (spread {spread_before:.2f} m before, '
        f'{spread_after:.2f} m after), and r measures how well estimates follow that '
        f'variation{errors}'
    )


def _finite_or_none(value: float) -> float | None:
    return float(value) if value is not None and math.isfinite(value) else None


def estimate_series(log: FlightLog, region: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stamps, raw, filtered) of one region's estimates; empty arrays when absent."""
    series = log.estimates.get(region)
    if series is None or not len(series):
        empty = np.empty(0)
        return empty, empty, empty
    return series[:, 0], series[:, 1], series[:, 2]


def near_collision_rates(
    log: FlightLog, switch_time: float | None, start: float, end: float
) -> dict[str, Any]:
    """Near collisions per minute before and after the vision switch."""
    stamps = log.near_collisions[:, 0] if len(log.near_collisions) else np.empty(0)
    result: dict[str, Any] = {'near_collisions_total': int(stamps.size)}
    if switch_time is None or not (start < switch_time < end):
        minutes = max(end - start, 1e-9) / 60.0
        result['near_collisions_per_minute'] = float(stamps.size / minutes)
        return result
    before = int(np.count_nonzero(stamps < switch_time))
    after = int(stamps.size - before)
    per_minute_before = before / ((switch_time - start) / 60.0)
    per_minute_after = after / ((end - switch_time) / 60.0)
    result.update(
        near_collisions_before_switch=before,
        near_collisions_after_switch=after,
        near_collisions_per_minute_before=per_minute_before,
        near_collisions_per_minute_after=per_minute_after,
        near_collision_reduction=(
            per_minute_before / per_minute_after if per_minute_after > 0 else None
        ),
    )
    return result


def summarise(
    log: FlightLog,
    region: str = 'front',
    window_s: float = 60.0,
    switch_time: float | None = None,
) -> dict[str, Any]:
    """The figures of a flight as plain data."""
    stamps, raw, filtered = estimate_series(log, region)
    truth = truth_at(log, stamps)
    start = float(log.ground_truth[0, 0]) if len(log.ground_truth) else 0.0
    end = float(log.ground_truth[-1, 0]) if len(log.ground_truth) else 0.0
    summary: dict[str, Any] = {
        'bag': str(log.path),
        'learner': log.learner,
        'region': region,
        'duration_s': end - start,
        'images': log.image_count,
        'estimates': int(stamps.size),
        'correlation_window_s': window_s,
        'vision_start_s': switch_time,
        'truncated_log': log.truncated,
    }
    if stamps.size:
        times, curve = correlation_over_time(stamps, raw, truth, window_s)
        _, curve_filtered = correlation_over_time(stamps, filtered, truth, window_s)
        last = stamps >= stamps[-1] - window_s
        summary.update(
            final_correlation=_finite_or_none(curve[-1]) if curve.size else None,
            final_correlation_filtered=(
                _finite_or_none(curve_filtered[-1]) if curve_filtered.size else None
            ),
            correlation_whole_flight=_finite_or_none(pearson(raw, truth)),
            correlation_last_window=_finite_or_none(pearson(raw[last], truth[last])),
            mean_absolute_error_m=mean_absolute_error(raw, truth),
            mean_absolute_error_last_window_m=mean_absolute_error(raw[last], truth[last]),
        )
        if switch_time is not None:
            before = stamps < switch_time
            summary['correlation_before_switch'] = _finite_or_none(
                pearson(raw[before], truth[before])
            )
            summary['correlation_after_switch'] = _finite_or_none(
                pearson(raw[~before], truth[~before])
            )
            summary['mean_absolute_error_before_switch_m'] = mean_absolute_error(
                raw[before], truth[before]
            )
            summary['mean_absolute_error_after_switch_m'] = mean_absolute_error(
                raw[~before], truth[~before]
            )
            summary['truth_spread_before_switch_m'] = spread(truth[before])
            summary['truth_spread_after_switch_m'] = spread(truth[~before])
            note = switch_note(summary)
            if note is not None:
                summary['correlation_after_switch_note'] = note
    if len(log.status):
        summary['training_samples'] = int(log.status[-1, 1])
        summary['learner_near_collisions'] = int(log.status[-1, 2])
        summary['learner_running_correlation'] = _finite_or_none(log.status[-1, 3])
    summary.update(near_collision_rates(log, switch_time, start, end))
    if log.estimate_age_ms is not None:  # the graph's lag from camera to controller
        summary['estimate_age_ms_mean'], summary['estimate_age_ms_max'] = log.estimate_age_ms
    if log.lockstep is not None:  # answers, timeouts and waits of a lockstep flight
        summary.update(log.lockstep)
    # wall_contacts counts every contact (with walls and obstacles); obstacle_contacts, in a
    # furnished room, those with its obstacles.
    for key, contacts in (
        ('wall_contacts', log.wall_contacts),
        ('obstacle_contacts', log.obstacle_contacts),
    ):
        if len(contacts):
            summary[key] = int(contacts[-1, 1])
            if switch_time is not None:
                summary[f'{key}_before_switch'] = count_at(contacts, switch_time)
    return summary


def count_at(counts: np.ndarray, time: float) -> int:
    """A cumulative count (rows of time, count: the simulator's contacts) as it stood at
    `time` (0 before its first row)."""
    before = counts[counts[:, 0] <= time] if len(counts) else counts
    return int(before[-1, 1]) if len(before) else 0


def note_of(log: FlightLog, region: str, window_s: float, switch_time: float | None) -> str:
    """The explaining line of the correlation plot (empty when there is nothing to say)."""
    if switch_time is None:
        return ''
    return switch_note(summarise(log, region, window_s, switch_time)) or ''


def _axes_vision_line(axes: Any, switch_time: float | None) -> None:
    if switch_time is not None:
        axes.axvline(switch_time, color='tab:green', linestyle='--', label='vision on')


def trouble_summary(troubles: Sequence[str]) -> dict[str, Any]:
    """Which troubles were on and the simulator values they set (empty when none)."""
    if not troubles:
        return {'names': [], 'values': {}}
    from delfly_sim_bridge.sim.troubles import trouble_values

    return {'names': list(troubles), 'values': trouble_values(troubles)}


def plot_correlation(
    log: FlightLog,
    path: Path,
    region: str,
    window_s: float,
    switch_time: float | None,
    troubles: Sequence[str] = (),
) -> None:
    """Correlation over time, raw and filtered (Fig. 4)."""
    import matplotlib.pyplot as plt

    stamps, raw, filtered = estimate_series(log, region)
    truth = truth_at(log, stamps)
    figure, axes = plt.subplots(figsize=(8, 4))
    if stamps.size:
        times, curve = correlation_over_time(stamps, raw, truth, window_s)
        _, curve_filtered = correlation_over_time(stamps, filtered, truth, window_s)
        axes.plot(times, curve, label=f'{region} estimate')
        axes.plot(times, curve_filtered, label=f'{region} estimate, low-pass', alpha=0.8)
    axes.axhspan(*PAPER_BAND, color='grey', alpha=0.15, label='paper, 600 s (simulation)')
    _axes_vision_line(axes, switch_time)
    axes.set_xlabel('time [s]')
    axes.set_ylabel(f'Pearson r over the last {window_s:g} s (less at the start)')
    curves = []
    if stamps.size:
        curves = [curve, curve_filtered]
    axes.set_ylim(*correlation_limits(curves))
    title = f'Correlation of estimate and ground truth — {log.learner or "learner"}'
    if troubles:
        title += f'\ntroubles: {", ".join(troubles)}'
    axes.set_title(title)
    axes.grid(alpha=0.3)
    axes.legend(loc='lower right')
    note = note_of(log, region, window_s, switch_time)
    if note:
        figure.text(0.01, 0.01, note, fontsize=7, wrap=True, va='bottom')
        figure.tight_layout(rect=(0, 0.08, 1, 1))
    else:
        figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def plot_estimates(log: FlightLog, path: Path, region: str, switch_time: float | None) -> None:
    """Estimated vs true distance: the whole flight and its last minute (Fig. 3)."""
    import matplotlib.pyplot as plt

    stamps, raw, filtered = estimate_series(log, region)
    truth = log.ground_truth
    figure, (whole, last) = plt.subplots(2, 1, figsize=(9, 6))
    for axes, start in ((whole, -math.inf), (last, (stamps[-1] - 60) if stamps.size else 0)):
        keep = stamps >= start
        shown = truth[truth[:, 0] >= start] if len(truth) else truth
        if len(shown):
            axes.plot(shown[:, 0], shown[:, 1], color='black', lw=1, label='ground truth')
        axes.plot(stamps[keep], raw[keep], '.', ms=2, alpha=0.5, label='estimate')
        axes.plot(stamps[keep], filtered[keep], lw=1.2, label='estimate, low-pass')
        axes.set_ylabel('distance [m]')
        axes.set_ylim(0, 6.5)
        axes.grid(alpha=0.3)
        if switch_time is not None and (not stamps.size or switch_time >= start):
            _axes_vision_line(axes, switch_time)
    whole.set_title(f'{region} distance estimates vs ground truth')
    whole.legend(loc='upper left', fontsize='small', ncol=4, framealpha=0.9)
    last.set_xlabel('time [s]')
    last.set_title('last minute')
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)


def obstacle_gaps(obstacles: Sequence[Obstacle], xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Horizontal distance of each (x, y) to the nearest obstacle's footprint (inf: none)."""
    gaps = np.full(np.shape(xs), np.inf)
    for item in obstacles:
        if isinstance(item, Box):
            x0, y0, x1, y1 = item.bounds()
            dx = np.maximum.reduce([x0 - xs, np.zeros_like(xs), xs - x1])
            dy = np.maximum.reduce([y0 - ys, np.zeros_like(ys), ys - y1])
            gap = np.hypot(dx, dy)
        else:
            gap = np.maximum(np.hypot(xs - item.x, ys - item.y) - item.radius, 0.0)
        gaps = np.minimum(gaps, gap)
    return gaps


def contact_points(
    log: FlightLog, room: tuple[float, float] | None, obstacles: Sequence[Obstacle] = ()
) -> np.ndarray:
    """(t, x, y, contacts) where the simulator counted new wall or obstacle contacts.

    The diagnostics give a cumulative count now and then; a rise between two of them is
    put where the path came closest to a wall or an obstacle in that interval (when the room
    is known), else at the later diagnostics' stamp.
    """
    contacts, trajectory = log.wall_contacts, log.trajectory
    if not len(contacts) or not len(trajectory):
        return np.empty((0, 4))
    points = []
    previous_t, previous_n = -math.inf, 0.0
    for t, n in contacts:
        if n > previous_n:
            inside = trajectory[(trajectory[:, 0] > previous_t) & (trajectory[:, 0] <= t)]
            if room is not None and len(inside):
                gap = np.minimum.reduce(
                    [inside[:, 1], room[0] - inside[:, 1], inside[:, 2], room[1] - inside[:, 2]]
                )
                gap = np.minimum(gap, obstacle_gaps(obstacles, inside[:, 1], inside[:, 2]))
                row = inside[int(np.argmin(gap))]
                points.append((row[0], row[1], row[2], n - previous_n))
            else:
                x = np.interp(t, trajectory[:, 0], trajectory[:, 1])
                y = np.interp(t, trajectory[:, 0], trajectory[:, 2])
                points.append((t, x, y, n - previous_n))
        previous_t, previous_n = t, max(previous_n, n)
    return np.array(points).reshape(-1, 4)


def _direction_arrows(axes: Any, part: np.ndarray, count: int = 12) -> None:
    """Arrows along the path, every len/count samples, pointing where it went next."""
    if len(part) < 3:
        return
    index = np.unique(np.linspace(0, len(part) - 2, count + 2).astype(int)[1:-1])
    dx = part[index + 1, 1] - part[index, 1]
    dy = part[index + 1, 2] - part[index, 2]
    norm = np.hypot(dx, dy)
    keep = norm > 0
    if not keep.any():
        return
    axes.quiver(
        part[index[keep], 1],
        part[index[keep], 2],
        dx[keep] / norm[keep],
        dy[keep] / norm[keep],
        angles='xy',
        scale_units='xy',
        scale=5.0,  # 0.2 m long
        width=0.006,
        color='tab:blue',
        label='direction of flight',
    )


def _draw_obstacles(axes: Any, obstacles: Sequence[Obstacle]) -> None:
    """The furniture seen from above: boxes as rectangles (hatched when lower than the
    camera's usual height, flown over), pillars as circles, each with its name."""
    from matplotlib.patches import Circle, Rectangle

    for index, item in enumerate(obstacles):
        style: dict[str, Any] = {
            'facecolor': 'tan',
            'edgecolor': 'saddlebrown',
            'alpha': 0.6,
            'label': 'furniture' if index == 0 else None,
        }
        if isinstance(item, Box):
            x0, y0, x1, y1 = item.bounds()
            low = item.height < FLOWN_OVER_BELOW_M
            patch: Any = Rectangle(
                (x0, y0), x1 - x0, y1 - y0, hatch='//' if low else None, **style
            )
        else:
            patch = Circle((item.x, item.y), item.radius, **style)
        axes.add_patch(patch)
        if item.name:
            axes.text(item.x, item.y, item.name, ha='center', va='center', fontsize=7)


def trajectory_figure(
    log: FlightLog,
    switch_time: float | None,
    room: tuple[float, float] | None = None,
    obstacles: Sequence[Obstacle] | None = None,
) -> Any:
    """Flight path before and after the vision switch (Fig. 6): the room's walls and
    furniture (when known), start and end, direction arrows, near collisions and contacts."""
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    room = room or log.room
    obstacles = log.obstacles if obstacles is None else obstacles
    trajectory = log.trajectory
    near = log.near_collisions
    contacts = contact_points(log, room, obstacles)
    noun = 'wall or obstacle contact' if obstacles else 'wall contact'
    phases = [('whole flight', -math.inf, math.inf)]
    if switch_time is not None:
        phases = [('before vision', -math.inf, switch_time), ('vision on', switch_time, math.inf)]
    figure, panels = plt.subplots(1, len(phases), figsize=(5 * len(phases), 6), squeeze=False)
    for axes, (title, start, end) in zip(panels[0], phases, strict=True):
        if room is not None:
            axes.add_patch(
                Rectangle(
                    (0.0, 0.0),
                    room[0],
                    room[1],
                    fill=False,
                    edgecolor='black',
                    linewidth=2.0,
                    label=f'walls ({room[0]:g} × {room[1]:g} m)',
                )
            )
        _draw_obstacles(axes, obstacles)
        if len(trajectory):
            part = trajectory[(trajectory[:, 0] >= start) & (trajectory[:, 0] < end)]
            axes.plot(part[:, 1], part[:, 2], lw=0.6, color='tab:blue', label='path')
            if len(part):
                _direction_arrows(axes, part)
                axes.plot(*part[0, 1:3], 'o', color='tab:green', ms=8, label='start')
                axes.plot(*part[-1, 1:3], 's', color='black', ms=7, label='end')
            hits = near[(near[:, 0] >= start) & (near[:, 0] < end)] if len(near) else near
            if len(hits):
                xs = np.interp(hits[:, 0], trajectory[:, 0], trajectory[:, 1])
                ys = np.interp(hits[:, 0], trajectory[:, 0], trajectory[:, 2])
                axes.plot(xs, ys, 'x', color='tab:red', label=f'{len(hits)} near collisions')
            touched = contacts[(contacts[:, 0] >= start) & (contacts[:, 0] < end)]
            if len(touched):
                total = int(touched[:, 3].sum())
                axes.plot(
                    touched[:, 1],
                    touched[:, 2],
                    '*',
                    color='tab:orange',
                    ms=11,
                    markeredgecolor='black',
                    label=f'{total} {noun}{"" if total == 1 else "s"}',
                )
            minutes = (min(end, trajectory[-1, 0]) - max(start, trajectory[0, 0])) / 60.0
            title = f'{title} ({minutes:.1f} min)'
        # The same extent in every panel (the room, or the whole flight's), so phases compare.
        if room is not None:
            axes.set_xlim(-0.2, room[0] + 0.2)
            axes.set_ylim(-0.2, room[1] + 0.2)
        elif len(trajectory):
            axes.set_xlim(trajectory[:, 1].min() - 0.2, trajectory[:, 1].max() + 0.2)
            axes.set_ylim(trajectory[:, 2].min() - 0.2, trajectory[:, 2].max() + 0.2)
        axes.set_title(title)
        axes.set_aspect('equal')
        axes.set_xlabel('x [m]')
        axes.set_ylabel('y [m]')
        axes.grid(alpha=0.3)
        if axes.get_legend_handles_labels()[0]:
            # Below the axes: the legend covers no part of the path.
            axes.legend(loc='upper center', bbox_to_anchor=(0.5, -0.12), fontsize='small', ncol=2)
    figure.tight_layout()
    return figure


def plot_trajectory(
    log: FlightLog,
    path: Path,
    switch_time: float | None,
    room: tuple[float, float] | None = None,
    obstacles: Sequence[Obstacle] | None = None,
) -> None:
    """The trajectory figure (trajectory_figure) as a PNG."""
    import matplotlib.pyplot as plt

    figure = trajectory_figure(log, switch_time, room, obstacles)
    figure.savefig(path, dpi=120, bbox_inches='tight')
    plt.close(figure)


def write_report(
    log: FlightLog,
    out_dir: Path,
    region: str = 'front',
    window_s: float = 60.0,
    switch_time: float | None = None,
    extra: dict[str, Any] | None = None,
    room: tuple[float, float] | None = None,
    troubles: Sequence[str] = (),
) -> dict[str, Any]:
    """Write the figures and summary.json into out_dir; returns the summary.

    room: (width, depth) of the simulated room, m, when the log does not say it. troubles:
    the simulator's troubles the flight had (delfly_sim_bridge.sim.troubles names).
    """
    import matplotlib

    matplotlib.use('Agg')
    out_dir.mkdir(parents=True, exist_ok=True)
    summary = summarise(log, region, window_s, switch_time)
    summary.update(extra or {})
    summary['troubles'] = trouble_summary(troubles)
    plot_correlation(
        log, out_dir / 'correlation_over_time.png', region, window_s, switch_time, troubles
    )
    plot_estimates(log, out_dir / 'estimates_vs_truth.png', region, switch_time)
    room = room or log.room
    if room is not None:
        summary['room_m'] = list(room)
    if log.obstacles:
        summary['obstacles'] = json.loads(describe(log.obstacles))
    plot_trajectory(log, out_dir / 'trajectory.png', switch_time, room)
    (out_dir / 'summary.json').write_text(json.dumps(summary, indent=2) + '\n')
    return summary
