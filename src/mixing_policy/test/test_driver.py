"""Unit tests of mixing_policy.driver (ROS-free): the rounds, checkpoints and rewinds of a schedule, the
two schedules speaking its protocol, and the in-process loop the headless trainer runs."""

import re
import sys
from dataclasses import fields as dc_fields
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

_SRC = Path(__file__).resolve().parents[2]
for _pkg in ('hnav_ros', 'harmonic_field', 'robot_sim', 'mixing_policy'):  # test the sources beside this file
    sys.path.insert(0, str(_SRC / _pkg))

from mixing_policy.agent import FixedMixAgent, FixedSchedule  # noqa: E402
from mixing_policy.driver import Schedule, Trial, TrialDriver, drive_sims  # noqa: E402


class Script(Schedule):
    """A schedule that logs every call: the trials of ``trials`` in order, one robot at a time each."""

    def __init__(self, robots, trials, learns=False):
        self.robots = robots
        self.learns = learns
        self.queue = list(trials)
        self.lanes = [None] * robots
        self.records = []
        self.log = []
        self.saved = []

    @property
    def done(self):
        return not self.queue and not self.running()

    def running(self):
        return [t for t in self.lanes if t is not None]

    def next_trial(self, lane=0):
        self.log.append(('next', lane))
        if self.lanes[lane] is None and self.queue:
            self.lanes[lane] = self.queue.pop(0)
        return self.lanes[lane]

    def act(self, pos, vel, lane=0):
        self.log.append(('act', lane, tuple(np.round(pos, 9))))
        return np.array([1.0, 0.0]), 0.1 * lane

    def end_trial(self, outcome, pos, vel, steps, time, lane=0):
        self.log.append(('end', lane, outcome))
        trial, self.lanes[lane] = self.lanes[lane], None
        rec = {'kind': trial.kind, 'index': trial.index, 'star': trial.star, 'start': list(trial.pos),
               'outcome': outcome, 'steps': steps, 'time_to_goal': time if outcome == 'goal' else None, 'robot': lane}
        self.records.append(rec)
        return rec

    def restart_trials(self):
        self.log.append(('restart',))

    def use_controller(self, controller):
        self.log.append(('controller', controller))

    def save(self, path):
        self.saved.append(path)
        Path(path).write_text('checkpoint')
        return True

    def load(self, path):
        self.log.append(('load', path))
        self.lanes = [None] * self.robots
        return True

    def report(self, record):
        return {'trial': len(self.records)}


def trials(n, kind='learn'):
    return [Trial(kind, (float(i), 0.0), (0.0, 0.0), None, i) for i in range(n)]


class LineSim:
    """Moves 1 m in x per step and reaches the 'goal' after ``steps[trial x]`` steps."""

    def __init__(self, steps):
        self.steps = steps

    def reset(self, pos, vel):
        self._pos, self._vel, self.n, self.goal_after = np.array(pos, float), np.array(vel, float), 0, \
            self.steps[int(pos[0])]

    pos = property(lambda self: self._pos.copy())
    vel = property(lambda self: self._vel.copy())

    def step(self, acc):
        self._pos[0] += 1.0
        self.n += 1
        event = 'goal' if self.n >= self.goal_after else None
        return SimpleNamespace(pos=self.pos, vel=self.vel, steps=self.n, t=self.n * 0.5, event=event)


# --------------------------------------------------------------------------- rounds
def test_one_robot_a_round_is_one_input():
    s = Script(1, trials(2))
    d = TrialDriver(s)
    assert d.assign() == [(0, s.lanes[0])] and d.busy and not d.holds(0)
    assert d.put_state(0, [0.0, 0.0], [0.0, 0.0])
    [a] = d.run_round()
    assert a.lane == 0 and a.end is None and a.acc.tolist() == [1.0, 0.0] and a.k == 0.0
    assert d.next_index == 0
    assert d.put_end(0, 'crash', np.array([1.5, 2.5]), np.zeros(2), 3, 1.5)
    [a] = d.run_round()
    assert a.end.index == 0 and a.end.end == (1.5, 2.5) and a.end.time == a.end.end_time == 1.5
    assert a.end.record['outcome'] == 'crash' and not d.busy and d.finished == 1 and d.next_index == 1
    [(lane, t)] = d.assign()
    assert (lane, t.index) == (0, 1)
    d.put_end(0, 'goal', np.zeros(2), np.zeros(2), 4, 2.0, end_time=99.0)
    assert d.run_round()[0].end.end_time == 99.0
    assert d.assign() == [] and d.done


def test_a_round_waits_for_every_robot_with_a_trial_and_runs_in_robot_order():
    s = Script(3, trials(2))
    d = TrialDriver(s)
    assert [lane for lane, _ in d.assign()] == [0, 1]       # robot 2 gets none: it holds no input
    assert d.holds(2) and not d.ready()
    assert not d.put_end(1, 'goal', np.zeros(2), np.zeros(2), 1, 0.5)
    assert d.put_state(0, [0.0, 0.0], [0.0, 0.0])
    s.log.clear()
    answers = d.run_round()
    assert [(a.lane, a.end is None) for a in answers] == [(0, True), (1, False)]
    assert s.log == [('act', 0, (0.0, 0.0)), ('end', 1, 'goal')]
    assert d.trials[0] is not None and d.trials[1] is None


def test_round_answers_come_one_robot_at_a_time_and_equal_run_round():
    """round_answers yields robot 0's answer before it computes robot 1's (a node sends each command as it
    comes, so the robots step while the round goes on), and gives run_round's answers and calls."""
    def started():
        s = Script(3, trials(3))
        d = TrialDriver(s)
        d.assign()
        d.put_state(0, [0.0, 0.0], [0.0, 0.0])
        d.put_end(1, 'goal', np.ones(2), np.zeros(2), 4, 0.4)
        d.put_state(2, [2.0, 0.0], [0.0, 0.0])
        s.log.clear()
        return s, d
    s, d = started()
    it = d.round_answers()
    first = next(it)
    assert first.lane == 0 and first.end is None and s.log == [('act', 0, (0.0, 0.0))]
    rest = list(it)
    s_ref, d_ref = started()
    ref = d_ref.run_round()
    assert s.log == s_ref.log
    got = [first] + rest
    assert [(a.lane, a.k, a.end is None) for a in got] == [(a.lane, a.k, a.end is None) for a in ref]
    assert all(np.array_equal(a.acc, b.acc) for a, b in zip(got, ref) if a.end is None)
    assert got[1].end.record == ref[1].end.record
    assert d.ready() is d_ref.ready() and d.trials == d_ref.trials


def test_a_robot_goes_on_as_soon_as_the_robots_before_it_did():
    """round_answers stops at the first robot whose input is missing and goes on from there once it is
    put; the next round's first robot may already be waiting."""
    s = Script(3, trials(3))
    d = TrialDriver(s)
    d.assign()
    assert d.put_state(0, [0.0, 0.0], [0.0, 0.0]) and not d.complete()
    assert [a.lane for a in d.round_answers()] == [0] and d.in_round and not d.ready()
    assert not d.put_state(0, [5.0, 0.0], [0.0, 0.0])      # robot 0's next state: it waits for robots 1, 2
    assert not d.put_state(2, [2.0, 0.0], [0.0, 0.0])
    with pytest.raises(RuntimeError, match='not complete'):
        d.run_round()
    assert d.put_state(1, [1.0, 0.0], [0.0, 0.0])
    assert [a.lane for a in d.round_answers()] == [1, 2] and not d.in_round
    assert d.ready() and [a.lane for a in d.round_answers()] == [0]
    assert [e[2][0] for e in s.log if e[0] == 'act'] == [0.0, 1.0, 2.0, 5.0]


@pytest.mark.parametrize('seed', range(4))
def test_robot_by_robot_as_inputs_come_gives_the_rounds_of_drive_sims(seed):
    """A node that processes each robot as soon as it may (the robots' answers arrive in any order, after
    random delays) makes the schedule calls, and gets the records, of the headless round loop."""
    steps = {i: 1 + (3 * i + seed) % 4 for i in range(7)}
    ref = Script(3, trials(7))
    drive_sims(TrialDriver(ref), [LineSim(steps) for _ in range(3)])
    s = Script(3, trials(7))
    d = TrialDriver(s)
    sims = [LineSim(steps) for _ in range(3)]
    rng = np.random.default_rng(seed)
    pending = []                        # (arrival time, lane, input): the messages in flight
    now, ends = 0.0, []

    def send(lane, item):
        pending.append((now + rng.exponential(1.0), lane, item))

    def start(new):
        for lane, trial in new:
            sims[lane].reset(np.asarray(trial.pos, float), np.zeros(2))
            send(lane, ('state', sims[lane].pos, sims[lane].vel))
    start(d.assign())
    while pending:
        pending.sort(key=lambda p: p[0])
        now, lane, item = pending.pop(0)
        ready = d.put_state(lane, *item[1:]) if item[0] == 'state' else d.put_end(lane, *item[1:])
        while ready:
            for a in d.round_answers():
                if a.end is not None:
                    ends.append(a.end)
                    continue
                r = sims[a.lane].step(a.acc)
                send(a.lane, ('state', r.pos, r.vel) if r.event is None else ('end', r.event, r.pos, r.vel,
                                                                                r.steps, r.t))
            if d.in_round:
                break
            if ends:
                ends = []
                start(d.assign())
            ready = d.ready()
    assert d.done and s.log == ref.log and s.records == ref.records


def test_inputs_out_of_turn_are_refused(bad_input):
    d = TrialDriver(Script(2, trials(1)))
    d.assign()
    with bad_input.case('driver: a state for a robot without a trial'):
        with pytest.raises(RuntimeError, match='robot 1: no trial'):
            d.put_state(1, [0.0, 0.0], [0.0, 0.0])
    d.put_state(0, [0.0, 0.0], [0.0, 0.0])
    with bad_input.case('driver: two inputs of one robot in a round'):
        with pytest.raises(RuntimeError, match='a second input in one round'):
            d.put_end(0, 'goal', np.zeros(2), np.zeros(2), 1, 0.5)
    d.run_round()
    with bad_input.case('driver: a round before every input is in'):
        with pytest.raises(RuntimeError, match='not complete'):
            d.run_round()


# --------------------------------------------------------------------------- checkpoints and rewinds
def test_checkpoint_only_between_trials(tmp_path):
    path = str(tmp_path / 'ckpt')
    s = Script(2, trials(3), learns=True)
    d = TrialDriver(s, path)
    d.assign()
    assert not d.checkpoint() and s.saved == []             # robots run trials
    for lane in (0, 1):
        d.put_end(lane, 'goal', np.zeros(2), np.zeros(2), 1, 0.5)
    d.run_round()
    assert d.checkpoint() and s.saved == [path]
    assert not TrialDriver(s).checkpoint()                  # no file, no checkpoint


def test_rewind_reloads_the_checkpoint_or_restarts_the_running_trials(tmp_path):
    path = tmp_path / 'ckpt'
    s = Script(1, trials(2), learns=True)
    d = TrialDriver(s, str(path))
    [(_, first)] = d.assign()
    d.put_state(0, [0.0, 0.0], [0.0, 0.0])
    assert not d.rewind()                                   # no checkpoint written yet: the trial restarts
    assert s.log[-1] == ('restart',) and not d.busy and d.holds(0)
    assert d.assign() == [(0, first)]                       # the same trial again
    path.write_text('x')
    assert d.rewind() and s.log[-1] == ('load', str(path))


def test_pause_saves_when_idle_and_warns_only_for_unsaved_learning(tmp_path):
    learning = Script(1, trials(2), learns=True)
    d = TrialDriver(learning)
    d.assign()
    assert not d.pause() and not d.busy                     # mid-trial, learning, no checkpoint file
    assert TrialDriver(Script(1, trials(2))).pause()        # nothing learned: the trial is simply run again
    d = TrialDriver(learning, str(tmp_path / 'ckpt'))
    assert d.pause()                                        # the checkpoint from the last trial stands
    idle = Script(1, [], learns=True)
    assert TrialDriver(idle, str(tmp_path / 'idle')).pause() and idle.saved == [str(tmp_path / 'idle')]


def test_new_eval_point_once_per_evaluation():
    s = Script(1, [])
    d = TrialDriver(s)
    assert not d.new_eval_point()
    s.eval_points = 2
    assert d.new_eval_point() and not d.new_eval_point()


def test_write_results(tmp_path):
    s = Script(1, [])
    d = TrialDriver(s)
    assert not d.write_results(str(tmp_path / 'r.json'))      # a schedule without results writes none
    s.results = lambda: {'curve': [1.5]}
    assert not d.write_results('')
    assert d.write_results(str(tmp_path / 'r.json')) and (tmp_path / 'r.json').read_text() == '{"curve": [1.5]}'
    assert not (tmp_path / 'r.json.tmp').exists()


def test_report_fields_are_trial_report_fields():
    trial_report = pytest.importorskip('hnav_ros.trial_report')   # the codec needs diagnostic_msgs
    s = Script(1, trials(1))
    d = TrialDriver(s)
    d.assign()
    d.put_end(0, 'goal', np.array([1.0, 2.0]), np.array([3.0, -4.0]), 7, 3.5)
    [a] = d.run_round()
    fields = d.report(a.end)
    assert fields == dict(index=0, kind='learn', outcome='goal', steps=7, start=(0.0, 0.0), end=(1.0, 2.0),
                          end_time=3.5, end_speed=5.0, time_to_goal=3.5, robot=0, trial=1)
    report = trial_report.TrialReport(k=0.0, **fields)
    assert trial_report.from_status(trial_report.to_status(report)) == report
    assert set(fields) | {'k'} <= {f.name for f in dc_fields(trial_report.TrialReport)}


# --------------------------------------------------------------------------- the in-process loop
def test_drive_sims_runs_the_rounds():
    s = Script(2, trials(3))
    steps = {0: 2, 1: 1, 2: 1}
    seen, ends = [], []
    drive_sims(TrialDriver(s), [LineSim(steps), LineSim(steps)],
               on_step=lambda lane, pos, t, k: seen.append((lane, float(pos[0]), t, k)), on_trial=ends.append)
    acts = [e for e in s.log if e[0] in ('act', 'end')]
    # round 1: both start; round 2: robot 0 acts again, robot 1 ends; robot 1 gets trial 2 (start x = 2)
    assert acts == [('act', 0, (0.0, 0.0)), ('act', 1, (1.0, 0.0)),
                    ('act', 0, (1.0, 0.0)), ('end', 1, 'goal'),
                    ('end', 0, 'goal'), ('act', 1, (2.0, 0.0)),
                    ('end', 1, 'goal')]
    assert seen == [(0, 0.0, 0.0, 0.0), (1, 1.0, 0.0, 0.1), (0, 1.0, 0.5, 0.0), (1, 2.0, 0.0, 0.1)]
    assert [(e.lane, e.index, e.time) for e in ends] == [(1, 0, 0.5), (0, 1, 1.0), (1, 2, 0.5)]
    assert s.done


def test_drive_sims_stops_after_n_trials_when_no_robot_runs():
    s = Script(2, trials(4))
    drive_sims(TrialDriver(s), [LineSim({i: 1 for i in range(4)}) for _ in range(2)], stop_after=1)
    assert len(s.records) == 2 and not s.running() and len(s.queue) == 2   # both ended in one round


# --------------------------------------------------------------------------- the fixed schedule
class FakeController:
    def __init__(self, gain):
        self.gain = gain

    def command(self, pos, vel, k):
        return np.array([self.gain, k]), {'k_used': k}


def test_fixed_schedule_speaks_the_protocol(bad_input):
    s = FixedSchedule(FixedMixAgent(FakeController(1.0), 0.25), [(1.0, 2.0), (3.0, 4.0)])
    assert isinstance(s, Schedule) and not s.learns and not s.maps_k and s.robots == 1
    t = s.next_trial()
    assert t.kind == 'fixed' and t.pos == (1.0, 2.0) and s.next_trial(0) is t and s.running() == [t]
    s.restart_trials()
    assert s.next_trial() is t                              # an interrupted trial is run again
    s.use_controller(FakeController(2.0))
    acc, k = s.act([1.0, 2.0], [0.0, 0.0])
    assert acc.tolist() == [2.0, 0.25] and k == 0.25 and s.agent.k == 0.25
    rec = s.end_trial('goal', [5.0, 5.0], [0.0, 0.0], 10, 1.0)
    assert rec['time_to_goal'] == 1.0 and s.records == [rec] and s.report(rec) == {} and s.results() is None
    assert not s.save('x') and not s.load('x') and s.eval_points == 0
    with bad_input.case('fixed schedule: robot 1'):
        with pytest.raises(ValueError, match='robot 0 only'):
            s.next_trial(1)
    with bad_input.case('fixed schedule: end_trial outside a trial'):
        with pytest.raises(RuntimeError, match='outside a trial'):
            s.end_trial('goal', [0.0, 0.0], [0.0, 0.0], 1, 0.1)
    with pytest.raises(ValueError, match='no k map'):
        s.k_map()


# --------------------------------------------------------------------------- a learning session
@pytest.fixture(scope='module')
def room():
    """A 6 m x 4 m room with a wall stub, fields solved for a goal on the right."""
    torch = pytest.importorskip('torch')
    torch.set_num_threads(1)
    from harmonic_field.fields import compute_fields
    from harmonic_field.grid import inflate
    from harmonic_field.maps import OccupancyMap, obstacle_mask
    from mixing_policy.controller import ControllerParams, FieldSampler, MixedController
    from robot_sim.dynamics import PointMassSim, SimParams
    res = 0.2
    data = np.zeros((20, 30), np.int8)
    data[6:14, 14] = 100
    omap = OccupancyMap(data, res, (0.0, 0.0))
    f = compute_fields(omap, (5.0, 2.0))
    blocked = inflate(obstacle_mask(omap), 0.2, res)
    cp = ControllerParams()
    return SimpleNamespace(
        f=f, res=res, cp=cp,
        controller=lambda: MixedController(FieldSampler(f.dir_dirichlet, f.dir_neumann, f.clearance, res, (0.0, 0.0)),
                                           cp),
        sim=lambda: PointMassSim(blocked, res, (0.0, 0.0), f.goal_xy, SimParams(max_steps=200)))


def session(room, robots=1):
    from mixing_policy.session import GridInfo, LearningSession, SessionConfig
    f = room.f
    grid = GridInfo(f.dir_dirichlet, f.dir_neumann, f.clearance, room.res, (0.0, 0.0), room.cp.v_max, room.cp.a_max)
    return LearningSession(room.controller(), grid, [(1.0, 1.0), (1.0, 3.0)],
                           SessionConfig(trials=4, eval_every=2, seed=3), dt=0.1, max_steps=200, robots=robots)


def plain_loop(s, sim):
    """One robot written out: trial after trial, act and step until its end."""
    while (trial := s.next_trial()) is not None:
        sim.reset(np.asarray(trial.pos, float), np.asarray(trial.vel, float))
        while True:
            r = sim.step(s.act(sim.pos, sim.vel)[0])
            if r.event is not None:
                s.end_trial(r.event, r.pos, r.vel, r.steps, r.t)
                break


def test_learning_session_through_the_driver_equals_the_plain_loop(room):
    torch = pytest.importorskip('torch')
    a, b = session(room), session(room)
    plain_loop(a, room.sim())
    ends = []
    drive_sims(TrialDriver(b), [room.sim()], on_trial=ends.append)
    assert b.records == a.records and b.curve == a.curve and b.done
    assert torch.equal(a.learner.net.weight, b.learner.net.weight)
    assert [e.index for e in ends] == list(range(len(b.records)))
    assert b.learns and b.maps_k and b.report(b.records[-1])['trial'] == 4


def test_an_interrupted_learning_trial_is_redone_exactly_from_the_checkpoint(room, tmp_path):
    torch = pytest.importorskip('torch')
    ref = session(room)
    drive_sims(TrialDriver(ref), [room.sim()])
    s = session(room)
    d = TrialDriver(s, str(tmp_path / 'ckpt'))
    sims = [room.sim()]
    drive_sims(d, sims, stop_after=6)                      # the baselines and the first evaluation
    assert d.checkpoint()
    [(_, trial)] = d.assign()
    assert trial.kind == 'learn'
    sims[0].reset(np.asarray(trial.pos, float), np.asarray(trial.vel, float))
    for _ in range(25):                                     # part of the next trial (it learns), then a stall
        sims[0].step(s.act(sims[0].pos, sims[0].vel)[0])
    assert d.rewind()                                       # back to the checkpoint: nothing of it survives
    drive_sims(d, sims)
    assert s.records == ref.records and torch.equal(s.learner.net.weight, ref.learner.net.weight)


def test_no_schedule_type_branches_in_the_sources():
    """The schedules speak one protocol: nothing tests which one it has."""
    pattern = re.compile(r'isinstance\([^)]*(Schedule|LearningSession)\b')
    hits = [f'{p}:{i}' for p in _SRC.glob('*/*/*.py') for i, line in enumerate(p.read_text().splitlines(), 1)
            if pattern.search(line) and '/test/' not in str(p)]
    assert hits == []

