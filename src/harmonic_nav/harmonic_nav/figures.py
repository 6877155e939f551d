"""``hnav figures``: the paper's Figures 2 and 3 redrawn from a run's results.json and its rerun recording.

==================  ===============================================================  ============
figure              what                                                             paper
==================  ===============================================================  ============
environment         the map, the goal region and the star starts                     2A / 3A
trajectories        Dirichlet, Neumann and learned trajectories from two stars,      2B-C / 3A-B
                    one circle per time step (from the recording)
k_map               greedy k at zero velocity per cell, darker = more Neumann        2D / 3C
learning_curve      greedy evaluation time vs learning trials, pure-policy lines;    2E / 3D
                    with an experiment (``--seeds DIR``) the mean and 95% band
==================  ===============================================================  ============

The files are named after the paper's figures (:data:`NAMES`: fig2a_environment, fig2bc_trajectories,
fig2d_k_map, fig2e_learning_curve; fig3a_environment, fig3ab_trajectories, fig3c_k_map,
fig3d_learning_curve; fig_<what> for other maps). Every figure is a PNG of :data:`FIGSIZE` inches at :data:`DPI`.
The map figures show the known part of the map with a margin (``harmonic_field.maps.known_bounds``): the whole
of a fully known map, the explored island of a mostly unknown one.
"""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from .envs import EnvError
from .recording import TYPE_COLORS, MapGeometry, k_map_image, map_image

DPI = 100
FIGSIZE = {'environment': (6.4, 3.6), 'trajectories': (12.0, 6.0), 'k_map': (7.2, 3.6), 'learning_curve': (6.4, 4.0)}
#: file names per environment: the paper's figure letters (Fig. 2 two-room, Fig. 3 horseshoe)
NAMES = {'two_room': {'environment': 'fig2a_environment', 'trajectories': 'fig2bc_trajectories',
                      'k_map': 'fig2d_k_map', 'learning_curve': 'fig2e_learning_curve'},
         'horseshoe': {'environment': 'fig3a_environment', 'trajectories': 'fig3ab_trajectories',
                       'k_map': 'fig3c_k_map', 'learning_curve': 'fig3d_learning_curve'}}
DEFAULT_NAMES = {k: 'fig_' + k for k in FIGSIZE}
TRIAL_PATH = re.compile(r'^/world/trials/(dirichlet|neumann|learned|exploration)/(\d+)$')


class FigureError(EnvError):
    """A run directory figures cannot be made from (one line)."""


def _read_json(path: Path, what: str) -> dict:
    if not path.is_file():
        raise FigureError(f'{path} is missing: is {path.parent} a finished hnav run ({what})?')
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise FigureError(f'{path} is unreadable: {exc}') from None


def load_results(run_dir: Path) -> tuple[dict, dict]:
    """run.json and results.json of a run, checked against this version's format."""
    if not run_dir.is_dir():
        raise FigureError(f'run directory {run_dir} does not exist')
    spec = _read_json(run_dir / 'run.json', 'run.json')
    results = _read_json(run_dir / 'results.json', 'results.json')
    from mixing_policy.session import FORMAT_VERSION    # torch: after the checks that need nothing
    if results.get('format_version') != FORMAT_VERSION:
        raise FigureError(f'{run_dir / "results.json"} has format {results.get("format_version")!r}, this hnav reads '
                          f'{FORMAT_VERSION}: re-run it (hnav run --resume cannot convert it)')
    missing = [k for k in ('curve', 'pure', 'stars') if k not in results]
    if missing:
        raise FigureError(f'{run_dir / "results.json"} lacks {", ".join(missing)}')
    return spec, results


def recordings(run_dir: Path) -> list[Path]:
    """recording.rrd, recording.1.rrd, ... (a resumed run adds one per resume), in order."""
    def order(p: Path) -> int:
        m = re.match(r'recording(?:\.(\d+))?\.rrd$', p.name)
        return int(m.group(1) or 0) if m else -1
    return sorted((p for p in run_dir.glob('recording*.rrd') if order(p) >= 0), key=order)


def load_trials(paths: list[Path]) -> list[dict]:
    """Every finished trial in the recordings: type, number, pixel positions, k per step, outcome, time."""
    from rerun.chunk import RrdReader
    trials = []
    for file_no, path in enumerate(paths):
        try:
            chunks = RrdReader(path).stream().to_chunks()
        except Exception as exc:       # rerun raises its own error types for a damaged file
            raise FigureError(f'{path} is not a readable rerun recording: {exc}') from None
        for ch in chunks:
            m = TRIAL_PATH.match(ch.entity_path)
            if not m:
                continue
            rb = ch.to_record_batch()
            names = set(rb.schema.names)
            if 'Points2D:positions' not in names:
                continue
            pos = rb.column('Points2D:positions').to_pylist()
            ks = rb.column('k').to_pylist() if 'k' in names else [None] * len(pos)
            outcome = rb.column('outcome').to_pylist() if 'outcome' in names else [None] * len(pos)
            ttg = rb.column('time_to_goal').to_pylist() if 'time_to_goal' in names else [None] * len(pos)
            for i in range(len(pos)):
                if pos[i] is None:
                    continue
                t = ttg[i][0] if ttg[i] else None
                trials.append({'type': m.group(1), 'n': (file_no, int(m.group(2))), 'px': np.asarray(pos[i], float),
                               'k': np.asarray(ks[i] if ks[i] is not None else [], float),
                               'outcome': outcome[i][0] if outcome[i] else None,
                               'time_to_goal': None if t is None or t != t else float(t)})
    trials.sort(key=lambda t: t['n'])
    return trials


def _geometry(spec: dict, results: dict):
    from harmonic_field.maps import MapError, load_map
    try:
        omap = load_map(spec['map_yaml'])
    except (KeyError, MapError, OSError) as exc:
        raise FigureError(f'cannot load the run\'s map ({spec.get("map_yaml")}): {exc}') from None
    rows, cols = omap.shape
    return omap, MapGeometry(rows, cols, float(omap.resolution), tuple(map(float, omap.origin)))


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=DPI)
    import matplotlib.pyplot as plt
    plt.close(fig)
    return path


def map_axes(ax, omap, geo: MapGeometry, image=None, *, xlabel: bool = True, ylabel: bool = True) -> None:
    """The map (or ``image`` on the map's grid, e.g. the k map) in map pixels, framed on its known part,
    with ticks in the map frame's metres (the coordinates of ``--goal`` and ``--starts``, negative ones
    included); ``xlabel``/``ylabel``: name the axis (a grid of panels names only its outer ones)."""
    ax.imshow(map_image(omap.data) if image is None else image, extent=(0, geo.cols, geo.rows, 0),
              interpolation='nearest')
    (left, right), (top, bottom) = geo.px_bounds(omap.known_bounds())
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)           # image y grows downwards
    (x0, y0), (x1, y1) = geo.to_m([(left, bottom), (right, top)])
    xs, ys = metre_ticks(x0, x1), metre_ticks(y0, y1)
    ax.set_xticks(geo.to_px([(x, y0) for x in xs])[:, 0] if xs else [], [f'{x:g}' for x in xs])
    ax.set_yticks(geo.to_px([(x0, y) for y in ys])[:, 1] if ys else [], [f'{y:g}' for y in ys])
    ax.tick_params(labelsize=7, length=2, pad=1)
    if xlabel:
        ax.set_xlabel('x (m)', fontsize=8, labelpad=1)
    if ylabel:
        ax.set_ylabel('y (m)', fontsize=8, labelpad=1)


def metre_ticks(lo: float, hi: float, n: int = 6) -> list[float]:
    """Round tick values in [lo, hi] (metres), at most about ``n`` of them.

    >>> metre_ticks(-10.0, 10.0), metre_ticks(0.0, 25.6), metre_ticks(-2.1, 2.1)
    ([-10.0, -5.0, 0.0, 5.0, 10.0], [0.0, 5.0, 10.0, 15.0, 20.0, 25.0], [-2.0, -1.0, 0.0, 1.0, 2.0])
    """
    from matplotlib.ticker import MaxNLocator
    ticks = MaxNLocator(nbins=n, steps=[1, 2, 2.5, 5, 10]).tick_values(lo, hi)
    eps = 1e-9 * max(1.0, abs(hi - lo))
    return [round(float(t), 6) + 0.0 for t in ticks if lo - eps <= t <= hi + eps]


def _goal_and_stars(ax, spec, results, geo: MapGeometry, radius: float, numbers: bool = True) -> None:
    from matplotlib.patches import Circle
    g = geo.to_px([spec['goal']])[0]
    ax.add_patch(Circle(tuple(g), radius / geo.resolution, color='#ffc800', alpha=0.8, zorder=3))
    stars = geo.to_px(results['stars'])
    ax.plot(stars[:, 0], stars[:, 1], '*', color='black', markersize=11, zorder=4)
    if numbers:
        for i, (x, y) in enumerate(stars):
            ax.annotate(str(i), (x, y), xytext=(4, 4), textcoords='offset points', fontsize=9, zorder=5)


def trajectory_title(ttype: str, star: int, trial: dict, results: dict) -> str:
    r"""The title of a trajectory panel: the trial's time (or outcome); a learned trial that is not the
    run's last evaluation from that star (the recording ended before the run: a run resumed with
    ``--rerun off``) says so, with the last evaluation's time from results.json.

    >>> res = {'learned': {'times': [4.5, None]}}
    >>> trajectory_title('learned', 0, {'time_to_goal': 4.5, 'outcome': 'goal'}, res)
    'learned from star 0: 4.5 s'
    >>> trajectory_title('learned', 1, {'time_to_goal': 6.2, 'outcome': 'goal'}, res)
    'learned from star 1: 6.2 s\n(an earlier evaluation; the last: failed)'
    """
    when = f'{trial["time_to_goal"]:.1f} s' if trial['time_to_goal'] is not None else trial['outcome']
    final = (results.get('learned') or {}).get('times') or []
    if ttype == 'learned' and star < len(final) and final[star] != trial['time_to_goal']:
        end = f'{final[star]:.1f} s' if final[star] is not None else 'failed'
        when += f'\n(an earlier evaluation; the last: {end})'
    return f'{ttype} from star {star}: {when}'


def make_figures(run_dir: Path, *, seeds_dir: Path | None = None, stars: tuple[int, int] = (0, 1),
                 warn=None) -> list[Path]:
    """Write the figures into ``run_dir/figures/``; returns the files written.

    ``run_dir`` may also be an ``hnav experiment`` directory: its first seed's run is drawn and the
    learning curve shows the experiment's mean and band.
    """
    run_dir = Path(run_dir)
    if (run_dir / 'experiment.json').is_file() and not (run_dir / 'results.json').is_file():
        seeds_dir = seeds_dir or run_dir
        seed_runs = sorted(p for p in run_dir.glob('seed_*') if (p / 'results.json').is_file())
        if not seed_runs:
            raise FigureError(f'experiment {run_dir} holds no finished seed_* runs')
        out = run_dir / 'figures'
        run_dir = seed_runs[0]
    else:
        out = run_dir / 'figures'
    spec, results = load_results(run_dir)
    experiment = _read_json(Path(seeds_dir) / 'experiment.json', 'experiment.json') if seeds_dir else None
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FigureError(f'cannot write figures to {out}: {exc.strerror}') from None
    omap, geo = _geometry(spec, results)
    import matplotlib                   # after the run's files are checked: a bad directory is a fast error
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    names = NAMES.get(spec.get('env'), DEFAULT_NAMES)
    radius = float(results.get('goal_radius', 0.4))
    written = []

    # A: environment
    fig, ax = plt.subplots(figsize=FIGSIZE['environment'])
    map_axes(ax, omap, geo)
    _goal_and_stars(ax, spec, results, geo, radius)
    ax.set_title(f'{spec.get("env")}: goal and star starts')
    fig.tight_layout()
    written.append(_save(fig, out / f"{names['environment']}.png"))

    # B/C: trajectories from two stars
    rrds = recordings(run_dir)
    if not rrds:
        (warn or print)(f'no recording in {run_dir} (it ran with --rerun off): no trajectory figure')
    else:
        trials = load_trials(rrds)
        star_px = geo.to_px(results['stars'])
        chosen = [s for s in stars if 0 <= s < len(star_px)] or [0]
        fig, axes = plt.subplots(len(chosen), 3, figsize=FIGSIZE['trajectories'], squeeze=False)
        for row, s in enumerate(chosen):
            for col, ttype in enumerate(('dirichlet', 'neumann', 'learned')):
                ax = axes[row][col]
                map_axes(ax, omap, geo, xlabel=row == len(chosen) - 1, ylabel=col == 0)
                _goal_and_stars(ax, spec, results, geo, radius, numbers=False)
                from_star = [t for t in trials if t['type'] == ttype and len(t['px'])
                             and np.hypot(*(t['px'][0] - star_px[s])) < 1e-3]
                if from_star:
                    t = from_star[-1]          # the learned policy: its last greedy evaluation
                    color = np.array(TYPE_COLORS[ttype]) / 255
                    ax.scatter(t['px'][:, 0], t['px'][:, 1], s=5, facecolors='none', edgecolors=[color],
                               linewidths=0.5, zorder=6)
                    ax.set_title(trajectory_title(ttype, s, t, results), fontsize=10)
                else:
                    ax.set_title(f'{ttype} from star {s}: not recorded', fontsize=10)
        fig.suptitle('trajectories, one circle per time step (0.1 s)')
        fig.tight_layout()
        written.append(_save(fig, out / f"{names['trajectories']}.png"))

    # D: zero-velocity k map
    if results.get('k_map'):
        fig, ax = plt.subplots(figsize=FIGSIZE['k_map'])
        map_axes(ax, omap, geo, k_map_image(results['k_map']))
        _goal_and_stars(ax, spec, results, geo, radius, numbers=False)
        from matplotlib.cm import ScalarMappable
        from matplotlib.colors import LinearSegmentedColormap, Normalize
        cmap = LinearSegmentedColormap.from_list('k', [(1, 1, 1), (0, 0, 0)])
        from mpl_toolkits.axes_grid1 import make_axes_locatable
        # the bar beside the map itself, whatever the map's aspect (``ax=`` anchors a tall map at the right)
        cax = make_axes_locatable(ax).append_axes('right', size='3%', pad=0.1)
        fig.colorbar(ScalarMappable(Normalize(0, 1), cmap), cax=cax, label='k (0 = Dirichlet, 1 = Neumann)')
        # two lines: a tall map (the Nav2 warehouse) leaves the axes narrower than one line of it
        ax.set_title(f'greedy k at zero velocity after {results.get("trials")} trials\n'
                     f'(brown: obstacle, yellow: goal)', fontsize=10)
        fig.tight_layout()
        written.append(_save(fig, out / f"{names['k_map']}.png"))
    else:
        (warn or print)(f'{run_dir / "results.json"} holds no k map (primitive learner or --no-k-map): '
                        'no k-map figure')

    # E: learning curve
    fig, ax = plt.subplots(figsize=FIGSIZE['learning_curve'])
    pure = results['pure']
    for name in ('dirichlet', 'neumann'):
        if pure.get(name) is not None:
            ax.axhline(pure[name], color=np.array(TYPE_COLORS[name]) / 255, linestyle='--',
                       label=f'{name} {pure[name]:.2f} s')
    if experiment is not None:
        c = experiment['curve']
        x = [p['trials'] for p in c]
        ax.fill_between(x, [p['ci95'][0] for p in c], [p['ci95'][1] for p in c],
                        color=np.array(TYPE_COLORS['learned']) / 255, alpha=0.25, label='95% interval')
        ax.plot(x, [p['mean'] for p in c], color=np.array(TYPE_COLORS['learned']) / 255,
                label=f'learned, mean of {len(experiment["seeds"])} seeds')
    else:
        pts = [(p['trials'], p['mean_time_to_goal']) for p in results['curve'] if p['mean_time_to_goal'] is not None]
        if pts:
            ax.plot(*zip(*pts), 'o-', color=np.array(TYPE_COLORS['learned']) / 255, markersize=3,
                    label=f'learned (seed {results.get("seed")})')
    ax.set_xlabel('learning trials')
    ax.set_ylabel('mean time to goal from the stars (s)')
    ax.set_title(f'{spec.get("env")}: learning curve')
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    written.append(_save(fig, out / f"{names['learning_curve']}.png"))
    return written


def expected_size(kind: str) -> tuple[int, int]:
    """Pixel size of a figure kind ('environment', 'trajectories', 'k_map', 'learning_curve')."""
    w, h = FIGSIZE[kind]
    return int(round(w * DPI)), int(round(h * DPI))



def schedule_figure(world, doc: dict, path: Path) -> Path:
    """``hnav headroom --schedules --plot FILE``: from every star, pure Dirichlet's trajectory (thin, its
    colour) and the best k schedule's, one dot per step coloured by the k it used (the Dirichlet colour at
    0, the Neumann colour at 1), on the map."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.cm import ScalarMappable
    from matplotlib.colors import LinearSegmentedColormap, Normalize
    from mixing_policy.agent import ScheduleAgent

    from .headless import run_episode
    omap = world.omap
    rows, cols = omap.shape
    geo = MapGeometry(rows, cols, float(omap.resolution), tuple(map(float, omap.origin)))
    cmap = LinearSegmentedColormap.from_list('k', [np.array(TYPE_COLORS['dirichlet']) / 255,
                                                   np.array(TYPE_COLORS['neumann']) / 255])
    hold = max(int(round(doc['stars'][0]['best_schedule']['hold_s'] / world.sim_params.dt)), 1) \
        if doc['stars'] else 1
    sim, ctrl = world.sim(), world.controller()

    def replay(start, ks):
        r = run_episode(sim, ScheduleAgent(ctrl, tuple(ks), hold), start, record=True)
        return geo.to_px(r.trajectory[:-1]), np.array(r.ks)     # the position each k was chosen at

    w, h = FIGSIZE['trajectories']
    fig, ax = plt.subplots(figsize=(w * 0.75, h * 0.75))
    map_axes(ax, omap, geo)
    for s in doc['stars']:
        start = s['start']
        if s['dirichlet'] is not None:
            px, _ = replay(start, [0.0])
            ax.plot(px[:, 0], px[:, 1], '-', color=np.array(TYPE_COLORS['dirichlet']) / 255, lw=0.8, alpha=0.6,
                    zorder=3.2)
        b = s['best_schedule']
        if b['k'] is not None:
            px, used = replay(start, b['k'])
            ax.scatter(px[:, 0], px[:, 1], c=used, cmap=cmap, vmin=0.0, vmax=1.0, s=6, zorder=3.5)   # under the stars
    _goal_and_stars(ax, {'goal': world.fields.goal_xy}, {'stars': [s['start'] for s in doc['stars']]}, geo,
                    world.sim_params.goal_radius, numbers=False)
    fig.colorbar(ScalarMappable(Normalize(0, 1), cmap), ax=ax, label='k of the best schedule (0 = Dirichlet, '
                 '1 = Neumann)', fraction=0.03)
    m = doc['mean']
    ax.set_title(f'{doc["env"]}: best k schedule found per star (dots, one per 0.1 s step), mean '
                 f'{m["best_schedule"]["time"]:.2f} s; pure Dirichlet (line) {m["dirichlet"]:.2f} s', fontsize=10)
    fig.tight_layout()
    return _save(fig, Path(path))
