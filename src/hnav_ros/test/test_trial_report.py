"""The trial-report codec: TrialReport <-> diagnostic_msgs/DiagnosticStatus (no rclpy.init)."""
import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))     # test the sources beside this file

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue  # noqa: E402
from hnav_ros.trial_report import (  # noqa: E402
    SESSION_STATUS,
    TRIAL_STATUS,
    TrialReport,
    TrialReportError,
    from_status,
    session_status,
    to_status,
)

LEARN = TrialReport(index=41, kind='learn', outcome='crash', steps=212, start=(1.5, 0.1 + 0.2),
                    end=(3.25, -2.0000000000000004), end_time=1234.5678901234567, time_to_goal=None, k=0.0,
                    robot=2, trial=17, epsilon=0.3512, crashes=4, eval_points=3, last_eval=13.6, pure_mean=None)
BASELINE = TrialReport(index=0, kind='neumann', outcome='goal', steps=140, start=(2.0, 11.0), end=(9.1, 2.2),
                       end_time=14.0, time_to_goal=14.000000000000002, k=0.5, trial=0, epsilon=1.0, crashes=0,
                       eval_points=0, pure_mean=1e-300, end_speed=5e-324)


def values(st: DiagnosticStatus) -> dict:
    return {kv.key: kv.value for kv in st.values}


@pytest.mark.parametrize('report', [LEARN, BASELINE, TrialReport(index=3, kind='fixed', outcome='timeout', steps=7)])
def test_round_trip_is_exact(report):
    st = to_status(report)
    assert st.name == TRIAL_STATUS and st.message == report.outcome and st.hardware_id == 'mixing_policy'
    assert st.level == (DiagnosticStatus.OK if report.outcome == 'goal' else DiagnosticStatus.WARN)
    back = from_status(st)
    assert back == report
    assert type(back.index) is int and type(back.steps) is int
    assert all(type(x) is float for x in (back.start or ()) + (back.end or ()))


def test_values_read_as_plain_numbers_and_text():
    v = values(to_status(LEARN))
    assert v['kind'] == 'learn' and v['outcome'] == 'crash'
    assert v['index'] == '41' and v['steps'] == '212' and v['robot'] == '2' and v['crashes'] == '4'
    assert v['start_x'] == '1.5' and v['start_y'] == '0.30000000000000004' and v['end_y'] == '-2.0000000000000004'
    assert v['epsilon'] == '0.3512' and v['k'] == '0.0'
    # absent values are left out, never written as Python's 'None'
    assert 'time_to_goal' not in v and 'pure_mean' not in v
    assert not any(x in ('None', '') or x.startswith(('(', "'")) for x in v.values())
    assert set(v) == {'index', 'kind', 'outcome', 'steps', 'start_x', 'start_y', 'end_x', 'end_y', 'end_time', 'k',
                      'robot', 'trial', 'epsilon', 'crashes', 'eval_points', 'last_eval'}


def test_non_finite_numbers_survive():
    r = TrialReport(index=1, kind='eval', outcome='goal', steps=3, last_eval=math.inf, pure_mean=math.nan)
    back = from_status(to_status(r))
    assert back.last_eval == math.inf and math.isnan(back.pure_mean)


def test_as_dict_gives_lists_for_coordinates():
    d = BASELINE.as_dict()
    assert d['start'] == [2.0, 11.0] and d['end'] == [9.1, 2.2] and d['robot'] is None and d['steps'] == 140
    assert TrialReport(index=0, kind='eval', outcome='goal', steps=1).as_dict()['start'] is None


def test_a_hand_written_minimal_status_is_read():
    st = DiagnosticStatus(name=TRIAL_STATUS, message='goal', values=[
        KeyValue(key=k, value=v) for k, v in dict(index='0', kind='eval', outcome='goal', steps='5',
                                                  time_to_goal='0.5', end_x='2.5', end_y='11.0', end_time='0.5',
                                                  extra='ignored').items()])
    r = from_status(st)
    assert r == TrialReport(index=0, kind='eval', outcome='goal', steps=5, end=(2.5, 11.0), end_time=0.5,
                            time_to_goal=0.5)


def malformed(**changes) -> DiagnosticStatus:
    v = values(to_status(LEARN))
    v.update({k: x for k, x in changes.items() if x is not None})
    for k in [k for k, x in changes.items() if x is None]:
        del v[k]
    return DiagnosticStatus(name=TRIAL_STATUS, message='crash', values=[KeyValue(key=k, value=x) for k, x in v.items()])


@pytest.mark.parametrize('status, match', [
    (malformed(steps='abc'), r"steps = 'abc' is not a number"),
    (malformed(steps='1.5'), r"steps = '1.5' is not an integer"),
    (malformed(index=None), 'without index'),
    (malformed(kind=None, outcome=None), 'without kind, outcome'),
    (malformed(time_to_goal='None'), r"time_to_goal = 'None' is not a number"),     # Python repr: refused
    (malformed(epsilon='true'), 'epsilon'),
    (malformed(start_y=None), 'start_x and start_y come together'),
    (malformed(index='-1'), 'must be >= 0'),
    (malformed(index='null'), 'must be numbers'),
    (DiagnosticStatus(name='robot_sim/status'), 'is not a trial report'),
])
def test_malformed_status_is_a_clear_error(status, match, bad_input):
    with bad_input.case(f'trial report: {match}'):
        with pytest.raises(TrialReportError, match=match):
            from_status(status)
    assert issubclass(TrialReportError, ValueError)


def test_session_status():
    st = session_status('failed', DiagnosticStatus.ERROR, reason='no goal')
    assert (st.name, st.message, st.level, values(st)) == (SESSION_STATUS, 'failed', DiagnosticStatus.ERROR,
                                                           {'reason': 'no goal'})
