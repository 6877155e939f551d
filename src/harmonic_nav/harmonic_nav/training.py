"""Learning runs: ``hnav run`` through the ROS graph (default) or headless, with checkpoint and resume.

A run directory ``runs/<name>/`` holds
  run.json        what the run is (env, seed, trials, schedule, hyperparameters, via): checked on resume
  checkpoint.pt   the session after the last finished trial (written atomically after every trial)
  results.json    the learning curve, the pure Dirichlet/Neumann times, crashes, the zero-velocity k map
  recording.rrd   the rerun recording (``--rerun``; a resumed run writes recording.1.rrd, ...: nothing is
                  overwritten)
  figures/        ``hnav figures`` (PNG)
"""
from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import asdict, dataclass
from dataclasses import fields as dc_fields
from pathlib import Path

import torch
from mixing_policy.controller import ControllerParams
from mixing_policy.driver import write_json
from mixing_policy.learner import LearnerConfig
from mixing_policy.session import SessionConfig, atomic_save

from .envs import EnvError, Environment, known_environments, learner_config, yaml_value
from .headless import World, build_session, build_world, run_session

RESULTS_FORMAT = 1


class RunDirError(EnvError):
    """A run directory that cannot be used (missing, from another environment, incompatible)."""


#: Headless runs write their checkpoint at most this often (and after the last trial).
CHECKPOINT_EVERY_S = 2.0



def free_start_cells(world: World) -> int:
    """How many cells a learning trial may start in (each robot needs one to start from)."""
    from mixing_policy.session import start_cell_mask

    from .headless import grid_info
    return int(start_cell_mask(grid_info(world), world.controller_params.margin).sum())


def run_spec(env: Environment, cfg: SessionConfig, lcfg: LearnerConfig, via: str, learner: str = 'harmonic',
             robots: int = 1) -> dict:
    return {'format': RESULTS_FORMAT, 'env': env.name, 'learner': learner, 'robots': robots,
            'map_yaml': str(env.map_yaml),
            'goal': list(env.goal),
            'stars': [list(s) for s in env.starts], 'session': asdict(cfg), 'hyperparameters': lcfg.as_dict(),
            'controller': {f.name: env.params['mixing_policy'][f.name] for f in dc_fields(ControllerParams)
                           if f.name in env.params['mixing_policy']},
            'world': {f'{node}.{name}': env.params[node][name] for node, names in WORLD_PARAMS.items()
                      for name in names},
            'via': via}


#: The field's and the sim's parameters that make the world a run learned in: a resume must keep them
WORLD_PARAMS = {'harmonic_field': ('robot_radius', 'goal_radius'),
                'robot_sim': ('dt', 'a_max', 'robot_radius', 'goal_radius', 'max_steps')}


def saved_controller(saved: dict) -> dict | None:
    """The controller settings of a run.json (``saved``), with those that came later given the value that
    means what the controller did before them: ``creep_margin`` equal to ``margin`` (no creep),
    ``feedforward`` 0 (the plain PD law) and ``turn_brake_tries`` 1 (the PD's turn only).

    >>> saved_controller({'controller': {'margin': 0.1, 'kp': 8.0}})
    {'margin': 0.1, 'kp': 8.0, 'creep_margin': 0.1, 'feedforward': 0.0, 'turn_brake_tries': 1}
    """
    ctrl = saved.get('controller')
    if not isinstance(ctrl, dict):
        return ctrl
    ctrl = dict(ctrl)
    if 'margin' in ctrl:
        ctrl.setdefault('creep_margin', ctrl['margin'])
    if ctrl:
        ctrl.setdefault('feedforward', 0.0)
        ctrl.setdefault('turn_brake_tries', 1)
    return ctrl


def _differences(saved: dict, now: dict) -> str:
    """``'kp 8.0 (now 4.0), ...'``: the settings of ``saved`` that ``now`` gives another value (or lacks)."""
    keys = sorted(set(saved) | set(now))
    return ', '.join(f'{k} {saved.get(k, "unset")} (now {now.get(k, "unset")})' for k in keys
                     if saved.get(k) != now.get(k))


@dataclass(frozen=True)
class ResumeSettings:
    """What a resumed run takes from its run.json when it is not given an environment."""

    env: str | None
    learner: str
    trials: int
    seed: int
    eval_every: int
    robots: int
    map_yaml: str | None = None
    """The map of a ``--map`` run (its ``env`` is the map's name, no shipped environment), else None."""
    goal: tuple[float, float] | None = None
    """The run's goal and stars (a ``--goal`` or ``--starts`` given to a shipped environment included)."""
    stars: list[tuple[float, float]] | None = None


def resume_settings(run_dir: Path, *, trials: int | None = None, robots: int = 1) -> ResumeSettings | None:
    """The settings to resume the run in ``run_dir`` with, from its run.json: its environment, learner,
    seed, evaluation schedule and robots, and its trials unless ``trials`` (not None) asks for another
    number. ``robots`` stands in for a run.json without ``robots``; one without ``learner`` is a harmonic
    run (older run.json files have neither).

    None when there is no run.json: :func:`check_resume` then says what the directory lacks. An
    unreadable run.json (not JSON, no ``session``, ...) is a RunDirError. Whether the run matches what
    is resumed is :func:`check_resume`'s part (``train(resume=True)`` calls it).
    """
    path = run_dir / 'run.json'
    if not path.is_file():
        return None
    try:
        saved = json.loads(path.read_text())
        if not isinstance(saved, dict) or not isinstance(saved.get('session'), dict):
            raise ValueError('not a JSON object with a "session" object')
        env, learner = saved.get('env'), saved.get('learner', 'harmonic')
        if trials is None:          # the trials last asked for (a resume writes them), at least those done
            trials = max(int(saved['session']['trials']), _learn_done(run_dir / 'checkpoint.pt') or 0)
        custom = {}
        if saved.get('goal') is not None and saved.get('stars'):      # (older run.json files lack them)
            custom = dict(goal=tuple(float(v) for v in saved['goal']),
                          stars=[(float(x), float(y)) for x, y in saved['stars']])
        if env not in known_environments() and saved.get('map_yaml'):     # a --map run: its map too
            custom['map_yaml'] = str(saved['map_yaml'])
        return ResumeSettings(env=env, learner=learner, trials=trials, seed=saved['session']['seed'],
                              eval_every=saved['session']['eval_every'],
                              robots=int(saved.get('robots', robots)), **custom)
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise RunDirError(f'{path} is unreadable: {exc}') from None


def check_resume(run_dir: Path, spec: dict) -> dict:
    """Refuse (RunDirError) to resume ``run_dir`` with a run ``spec`` that does not match it; its run.json."""
    path = run_dir / 'run.json'
    if not run_dir.is_dir():
        raise RunDirError(f'resume directory {run_dir} does not exist')
    if not path.is_file() or not (run_dir / 'checkpoint.pt').is_file():
        from .cli_common import experiment_hint
        raise RunDirError(f'{run_dir} holds no run.json and checkpoint.pt to resume from{experiment_hint(run_dir)}')
    try:
        saved = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise RunDirError(f'{path} is unreadable: {exc}') from None
    if saved.get('env') != spec['env'] or saved.get('stars') != spec['stars'] or saved.get('goal') != spec['goal']:
        raise RunDirError(f'{run_dir} is a run of environment {saved.get("env")!r}, not {spec["env"]!r}')
    if int(saved.get('robots', 1)) != spec['robots']:
        raise RunDirError(f'{run_dir} is a run of {saved.get("robots", 1)} robots, not {spec["robots"]}')
    if saved.get('learner', 'harmonic') != spec['learner']:
        raise RunDirError(f'{run_dir} is a run of the {saved.get("learner")} learner, not {spec["learner"]}')
    for key, what in (('hyperparameters', 'learner hyperparameters'), ('controller', 'controller settings'),
                      ('world', 'field and sim settings')):
        if key == 'world' and key not in saved:      # a run.json from before these were written
            continue
        was = saved_controller(saved) if key == 'controller' else saved.get(key)
        if was != spec[key]:
            raise RunDirError(f'{run_dir} was made with other {what}: {_differences(was or {}, spec[key])}; '
                              'resume with the same settings')
    if saved['session']['seed'] != spec['session']['seed'] or \
            saved['session']['eval_every'] != spec['session']['eval_every']:
        raise RunDirError(f'{run_dir} was made with seed {saved["session"]["seed"]} and eval_every '
                          f'{saved["session"]["eval_every"]}')
    return saved


def _progress(total: int, quiet: bool):
    if quiet:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc='trials', unit='trial', file=sys.stderr, dynamic_ncols=True)


def advance_bar(bar, reports: list[dict]) -> None:
    """Move the progress ``bar`` to the learning trials done that the newest ``reports`` (trial reports, in
    arrival order) carry, with the crashes, and show the newest evaluation any report carries (the one
    after the last learning trial comes with the evaluation's own reports). Never back: with several
    robots a report held until its checkpoint is on disk arrives after the reports of later rounds."""
    moved = False
    learn = [r for r in reports if r.get('kind') == 'learn']
    if learn:
        newest = max(learn, key=lambda r: int(r['trial']))
        if int(newest['trial']) > bar.n:
            bar.n, bar.hnav_crashes, moved = int(newest['trial']), newest['crashes'], True
    evals = [r for r in reports if r.get('last_eval') is not None]
    if evals:
        latest = max(evals, key=lambda r: int(r.get('eval_points') or 0))
        points = int(latest.get('eval_points') or 0)
        if points > getattr(bar, 'hnav_eval_points', -1):
            bar.hnav_eval_points, bar.hnav_eval, moved = points, float(latest['last_eval']), True
    if not moved:
        return
    if getattr(bar, 'hnav_eval', None) is not None:
        bar.set_postfix(eval=f'{bar.hnav_eval:.2f}s', crashes=getattr(bar, 'hnav_crashes', 0), refresh=False)
    bar.refresh()


def train(env: Environment, run_dir: Path, cfg: SessionConfig, *, headless: bool = False,
          processes: bool = False, resume: bool = False, quiet: bool = False,
          domain_id: int | None = None, k_map: bool = True, learner: str = 'harmonic',
          world: World | None = None, rerun: str = 'off', warn=None, record: str | None = None,
          robots: int = 1, nodes: tuple[str, ...] = ('field', 'sim', 'policy'), pin_cpus: bool = True) -> dict:
    """Run (or resume) a learning session; write run.json, checkpoint.pt and results.json; return results.

    ``world``: the solved ``build_world(env)`` when the caller has it already (solved once, not again).
    ``rerun``: the recording sink (:func:`harmonic_nav.recording.parse_sink`); every sink but ``off``
    writes ``recording.rrd`` in the run directory. ``record``: an MCAP file of every topic (ROS runs only).
    ``nodes`` (ROS runs): the nodes this process starts (it must include the policy); the others run
    elsewhere on the ROS domain, e.g. the sims on another machine (``hnav up --nodes sim``).
    """
    from .recording import Recorder, parse_sink, resolve_sink
    parse_sink(rerun)                   # a bad --rerun fails before anything is written
    lcfg = learner_config(env, learner)
    via = 'headless' if headless else 'ros'
    spec = run_spec(env, cfg, lcfg, via, learner, robots)
    k_map = k_map and learner == 'harmonic'
    ckpt = run_dir / 'checkpoint.pt'
    state = None                        # the checkpoint resumed from, loaded once
    if resume:
        from mixing_policy.session import read_checkpoint
        saved = check_resume(run_dir, spec)
        try:
            state = read_checkpoint(ckpt)
        except ValueError as exc:       # a torn or foreign file; one the session cannot use, it refuses below
            raise RunDirError(f'{run_dir} cannot be resumed: {exc}') from None
        done = _learn_done_in(state)
        if done is not None and done > cfg.trials:
            raise RunDirError(f'{run_dir} already holds {done} learning trials, more than --trials {cfg.trials}: '
                              f'resume with --trials {done} or more')
        _write_trials(run_dir, saved, cfg.trials)
    else:
        if ckpt.exists():
            raise RunDirError(f'{run_dir} already holds a run; use --resume {run_dir} or another --name')
        try:
            run_dir.mkdir(parents=True, exist_ok=True)
            (run_dir / 'run.json').write_text(json.dumps(spec, indent=1))
        except OSError as exc:
            raise RunDirError(f'cannot write to run directory {run_dir}: {exc.strerror}') from None
    world = world if world is not None else build_world(env)
    rrd = recording_path(run_dir)
    sink = resolve_sink(rerun, rrd, warn)
    rec_id = f'{run_dir.name}-s{cfg.seed}'
    t0 = time.perf_counter()
    bar = _progress(cfg.trials, quiet)
    try:
        if headless:
            session = build_session(world, cfg, lcfg, learner, robots)
            if resume:
                session.load_state_dict(state)
            if bar is not None:
                bar.update(session.learn_done)

            last_save = [time.monotonic()]
            shown = [0]                             # evaluations shown on the bar

            def on_trial(rec):
                # the checkpoint grows with the records: headless runs (long ones) save it at most every
                # CHECKPOINT_EVERY_S seconds and at the end; a killed run redoes those trials identically
                if not session.running() and (session.done or time.monotonic() - last_save[0] >= CHECKPOINT_EVERY_S):
                    atomic_save(session.state_dict(), str(ckpt))
                    last_save[0] = time.monotonic()
                if bar is not None and (rec['kind'] == 'learn' or len(session.curve) > shown[0]):
                    if rec['kind'] == 'learn':
                        bar.update(1)
                    if session.curve:       # the evaluation after the last learning trial too
                        shown[0] = len(session.curve)
                        bar.set_postfix(eval=f'{session.curve[-1]["mean_time_to_goal"]:.2f}s',
                                        crashes=session.learn_crashes)
            recorder = Recorder.open(sink, rrd, recording_id=rec_id, warn=warn)
            try:
                if recorder is not None:
                    from .recording import record_world
                    record_world(recorder, world)
                run_session(world, session, on_trial=on_trial, recorder=recorder)
            finally:
                if recorder is not None:
                    recorder.close()
        else:
            recorder = None if sink == 'off' else {'sink': sink, 'path': str(rrd), 'recording_id': rec_id}
            if recorder is not None and resume and ckpt.exists():
                # the resumed trials' indices go on from the checkpoint's: the recorder logs from there
                recorder['first_trial'] = len(state['records'])
            session = _train_ros(env, world, run_dir, cfg, resume, processes, domain_id, bar, learner, lcfg, recorder,
                                 record, robots, nodes, pin_cpus)
    finally:
        if bar is not None:     # closed first: an interruption's message gets a line of its own
            bar.close()
    wall = time.perf_counter() - t0
    results = session.results()
    results.update(env=env.name, via=via, wall_s=round(wall, 3), resumed=resume, run_dir=str(run_dir),
                   goal=list(env.goal), goal_radius=world.sim_params.goal_radius,
                   recordings=[p.name for p in sorted(run_dir.glob('recording*.rrd'))])
    if k_map:
        results['k_map'] = session.k_map()
        results['k_map_info'] = {'resolution': world.omap.resolution, 'origin': list(world.omap.origin),
                                 'rows': world.omap.shape[0], 'cols': world.omap.shape[1],
                                 'meaning': 'greedy k at zero velocity per cell (row 0 = bottom); null = no free cell'}
    write_json(run_dir / 'results.json', results)
    return results


def _write_trials(run_dir: Path, saved: dict, trials: int) -> None:
    """A resume's --trials into run.json (``saved``: its content; the rest stays as the run made it), so that
    ``--resume DIR`` alone goes on to the total last asked for."""
    path = run_dir / 'run.json'
    if saved['session']['trials'] != trials:
        saved = {**saved, 'session': {**saved['session'], 'trials': trials}}
        tmp = path.with_name(path.name + '.tmp')
        try:
            tmp.write_text(json.dumps(saved, indent=1))
            os.replace(tmp, path)           # never a torn run.json
        except OSError as exc:
            raise RunDirError(f'cannot write to run directory {run_dir}: {exc.strerror}') from None


def _learn_done_in(state) -> int | None:
    """The learning trials a loaded checkpoint holds (None when it is not a session's state dict)."""
    return state['learn_done'] if isinstance(state, dict) and isinstance(state.get('learn_done'), int) else None


def _learn_done(ckpt: Path) -> int | None:
    """The learning trials a checkpoint file holds (None when it cannot say: torn, foreign or missing)."""
    from mixing_policy.session import read_checkpoint
    try:
        return _learn_done_in(read_checkpoint(ckpt))
    except ValueError:
        return None


def recording_path(run_dir: Path) -> Path:
    """recording.rrd, or the first free recording.N.rrd (a resumed run adds a file, never overwrites one)."""
    path, n = run_dir / 'recording.rrd', 0
    while path.exists():
        n += 1
        path = run_dir / f'recording.{n}.rrd'
    return path


def _train_ros(env, world, run_dir, cfg, resume, processes, domain_id, bar, learner, lcfg, recorder=None,
               record=None, robots=1, nodes=('field', 'sim', 'policy'), pin_cpus=True):
    from .runner import RunnerError, robot_namespaces, start_graph
    ckpt = run_dir / 'checkpoint.pt'
    args = ['-p', 'mixing_policy:mode:=learn', '-p', f'mixing_policy:learner:={learner}',
            '-p', f'mixing_policy:trials:={cfg.trials}',
            '-p', f'mixing_policy:eval_every:={cfg.eval_every}', '-p', f'mixing_policy:seed:={cfg.seed}',
            '-p', f'mixing_policy:checkpoint:={ckpt}',
            '-p', f'mixing_policy:resume:={"true" if resume else "false"}']
    defaults = LearnerConfig()
    for name in LearnerConfig.__dataclass_fields__:   # the node must use exactly this process's hyperparameters
        if getattr(lcfg, name) != getattr(defaults, name):
            args += ['-p', f'mixing_policy:learner.{name}:={yaml_value(getattr(lcfg, name))}']
    graph = start_graph(env, args, processes=processes, domain_id=domain_id, recorder=recorder, bag=record,
                        robots=robots, nodes=nodes, pin_cpus=pin_cpus)
    if 'sim' not in nodes and bar is not None:
        sims = ', '.join(f'/{ns}/robot_sim' if ns else '/robot_sim' for ns in robot_namespaces(robots))
        print(f'hnav: the policy waits for {sims} (started elsewhere on ROS domain '
              f'{domain_id if domain_id is not None else os.environ.get("ROS_DOMAIN_ID", "0")})',
              file=sys.stderr, flush=True)
    try:
        seen = [0]

        def progress():
            trials = graph.collector.trials
            if bar is not None and len(trials) > seen[0]:
                advance_bar(bar, trials[seen[0]:])
                seen[0] = len(trials)
            return graph.collector.done or bool(graph.collector.failed)

        budget = 600.0 + cfg.trials * env.params['robot_sim']['max_steps'] * 0.01
        if not graph.spin_until(progress, budget):
            raise RunnerError(f'learning did not finish within {budget:.0f} s')
        if graph.collector.failed:
            raise RunnerError(f'the policy node stopped: {graph.collector.failed}')
        if not graph.wait_recorder():
            print(f'hnav: error: the recorder logged {graph.collector.recorded} of {len(graph.collector.trials)} '
                  'trials before the deadline', file=sys.stderr)
        elif graph.collector.recorder_lost:
            print(f'hnav: warning: the recorder got no row for {graph.collector.recorder_lost} steps: some '
                  'trajectories in the recording have gaps', file=sys.stderr)
    finally:
        graph.shutdown()
    # the session itself lives in the policy node; rebuild it from its final checkpoint (same code)
    session = build_session(world, cfg, lcfg, learner, robots)
    session.load_state_dict(torch.load(ckpt, weights_only=False))
    return session
