"""The recorder node: subscribes to the harmonic_nav graph and logs it to rerun (:mod:`harmonic_nav.recording`).

Subscribes: /map, /harmonic/{dirichlet,neumann}/{gradient,potential}, /harmonic/clearance,
/harmonic/goal, /mixing/k_map (latched), /mixing/trace (every step, batched by the policy) and
/diagnostics (the policy's trial reports, :mod:`hnav_ros.trial_report`). Publishes 'hnav_recorder/status' on /diagnostics.

Messages may come in any order: a trial is logged once its result and all of its steps are in (the
result says how many) and the map is known; trials are logged in order.
The runner starts it in its own process (``python -m harmonic_nav.recorder_node``, parameters ``sink``
and ``path``): in the graph's process its callbacks would cost the lockstep loop a third of its rate
(benchmarks/loop.py). Tests build it in-process around a :class:`~harmonic_nav.recording.Recorder`.
It reports ``hnav_recorder/status`` (trials and steps recorded) on /diagnostics every second and
after each trial (at most one per ``STATUS_MIN_INTERVAL``, 0.1 s: the last one follows within it).
"""
from __future__ import annotations

import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped
from hnav_ros import qos
from hnav_ros.conversions import msg_to_grid
from hnav_ros.node_main import spin_node
from hnav_ros.ros_params import declare_parameters
from hnav_ros.trial_report import TRIAL_STATUS, TrialReport, TrialReportError, from_status
from nav_msgs.msg import OccupancyGrid
from rclpy.node import Node
from std_msgs.msg import Float32MultiArray, Float64MultiArray

from .recorder_params import PARAMS
from .recording import Recorder, RecordingError



#: seconds between two statuses at the least while trials are logged (the runner waits for the last)
STATUS_MIN_INTERVAL = 0.1

#: the latched grids the field node publishes for one goal; logged together once all are in
GRIDS = ('dir_dirichlet', 'dir_neumann', 'pot_dirichlet', 'pot_neumann', 'clearance')


class RecorderNode(Node):
    """Thin adapter: graph messages -> :class:`Recorder` calls."""

    def __init__(self, recorder: Recorder | None = None, **kwargs):
        super().__init__('hnav_recorder', **kwargs)
        p = self.p = declare_parameters(self, PARAMS)
        flat = p['stars']
        if len(flat) % 2:
            raise ValueError(f'hnav_recorder: stars must hold x, y pairs, got {len(flat)} numbers')
        self.stars = [(float(flat[i]), float(flat[i + 1])) for i in range(0, len(flat), 2)]
        self.owns_recorder = recorder is None
        if recorder is None:
            recorder = Recorder.open(p['sink'], p['path'] or None, warn=lambda m: self.get_logger().error(m),
                                     recording_id=p['recording_id'] or None, flush_every=p['flush_every'])
        self.rec = recorder
        self.grids: dict[str, np.ndarray] = {}
        self.goal = None
        self.goal_logged = None
        self.fields_logged = False
        self.traces: dict[int, list] = {}  # trial index -> its steps (rows of /mixing/trace) so far
        self.robot_rows: dict[int, list] = {}   # several robots: robot -> its rows not yet logged, in order
        self.results: dict[int, TrialReport] = {}  # trial index -> the policy's report, until logged
        self.next_index = p['first_trial']  # trials are logged in order, from the first of this run
        self.lost_steps = 0
        self.eval_points = 0
        self.k_map_pending = None
        self.trials = 0                    # learning trials done, as the policy reports them
        self.create_subscription(OccupancyGrid, qos.MAP, self.map_callback, qos.LATCHED)
        for name in ('dirichlet', 'neumann'):
            self.create_subscription(Float32MultiArray, qos.GRADIENT[name],
                                     lambda m, n=name: self.grid_callback('dir_' + n, m), qos.LATCHED)
            self.create_subscription(Float64MultiArray, qos.POTENTIAL[name],
                                     lambda m, n=name: self.grid_callback('pot_' + n, m), qos.LATCHED)
        self.create_subscription(Float32MultiArray, qos.CLEARANCE, lambda m: self.grid_callback('clearance', m),
                                 qos.LATCHED)
        self.create_subscription(PoseStamped, qos.ACTIVE_GOAL, self.goal_callback, qos.LATCHED)
        self.create_subscription(Float32MultiArray, qos.K_MAP, self.k_map_callback, qos.LATCHED)
        # every step arrives through the policy's batched /mixing/trace, not /odom and /mixing/k: a
        # subscriber per step would cost the lockstep loop a third of its rate (benchmarks/loop.py)
        self.create_subscription(Float64MultiArray, qos.TRACE, self.trace_callback, qos.EVENTS)
        self.create_subscription(DiagnosticArray, qos.DIAGNOSTICS, self.diagnostics_callback, qos.EVENTS)
        self.diag_pub = self.create_publisher(DiagnosticArray, qos.DIAGNOSTICS, qos.EVENTS)
        self.recorded = 0                  # trials logged
        self.steps_recorded = 0
        self.status_due = False            # a trial was logged since the last status
        self.status_at = 0.0               # monotonic time of the last status
        self.status_timer = self.create_timer(STATUS_MIN_INTERVAL, self.status_tick)
        self.publish_status()

    def status_tick(self) -> None:
        """The status once a second, and within STATUS_MIN_INTERVAL of a logged trial."""
        if self.status_due or time.monotonic() - self.status_at >= 1.0:
            self.publish_status()

    def trial_logged(self) -> None:
        """After a trial: the status now, unless one went out less than STATUS_MIN_INTERVAL ago (then the
        timer sends it): a status per trial cost the recorder a fifth of its CPU (benchmarks/loop.py)."""
        if time.monotonic() - self.status_at >= STATUS_MIN_INTERVAL:
            self.publish_status()
        else:
            self.status_due = True

    def publish_status(self) -> None:
        """'hnav_recorder/status' on /diagnostics: trials and steps recorded (the runner waits for them)."""
        self.status_due = False
        self.status_at = time.monotonic()
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()
        values = {'trials': self.recorded, 'steps': self.steps_recorded, 'lost_steps': self.lost_steps,
                  'waiting_for_map': not self.ready,
                  'recording': self.rec is not None}
        arr.status = [DiagnosticStatus(level=DiagnosticStatus.OK, name='hnav_recorder/status',
                                       message='recording' if self.rec is not None else 'off',
                                       hardware_id='hnav_recorder',
                                       values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])]
        self.diag_pub.publish(arr)

    @property
    def ready(self) -> bool:
        return self.rec is not None and self.rec.geo is not None

    # -- latched world ------------------------------------------------------------------------
    def map_callback(self, msg: OccupancyGrid) -> None:
        if self.rec is None:
            return
        rows, cols = int(msg.info.height), int(msg.info.width)
        data = np.frombuffer(msg.data, dtype=np.int8)
        if data.size != rows * cols or rows == 0:
            self.get_logger().error(f'/map rejected: {data.size} cells for {rows}x{cols}')
            return
        self.rec.set_map(data.reshape(rows, cols), float(msg.info.resolution),
                         (msg.info.origin.position.x, msg.info.origin.position.y))
        if self.stars:
            self.rec.set_stars(self.stars)
        self.try_world()
        self.finish_ready()                # trials that came before the map

    def grid_callback(self, name: str, msg) -> None:
        try:
            self.grids[name] = msg_to_grid(msg)
        except ValueError as exc:
            self.get_logger().error(f'{name} grid rejected: {exc}')
            return
        self.fields_logged = False
        self.try_world()

    def goal_callback(self, msg: PoseStamped) -> None:
        self.goal = (msg.pose.position.x, msg.pose.position.y)
        self.try_world()

    def try_world(self) -> None:
        if not self.ready:
            return
        if self.goal is not None and self.goal != self.goal_logged:
            self.goal_logged = self.goal
            self.rec.set_goal(self.goal, self.p['goal_radius'])
        g = self.grids
        if self.fields_logged or not all(n in g for n in GRIDS):
            return
        shape = (self.rec.geo.rows, self.rec.geo.cols)
        if any(v.shape[:2] != shape for v in g.values()):
            return                         # grids of another map (yet): wait for the matching set
        self.rec.set_fields(g['clearance'] > 0, g['pot_dirichlet'], g['pot_neumann'],
                            g['dir_dirichlet'], g['dir_neumann'])
        self.fields_logged = True
        if self.k_map_pending is not None:
            self.k_map_callback(self.k_map_pending)

    def k_map_callback(self, msg: Float32MultiArray) -> None:
        if not self.ready:
            self.k_map_pending = msg
            return
        self.k_map_pending = None
        try:
            kmap = msg_to_grid(msg)
        except ValueError as exc:
            self.get_logger().error(f'k map rejected: {exc}')
            return
        self.rec.k_map(kmap, self.trials)

    # -- the loop -------------------------------------------------------------------------------
    def trace_callback(self, msg: Float64MultiArray) -> None:
        try:
            rows = msg_to_grid(msg)
            if rows.ndim != 2 or rows.shape[1] not in (7, 8):
                raise ValueError(f'expected rows x 8 (trial, t, x, y, vx, vy, k, robot), got {rows.shape}')
        except ValueError as exc:
            self.get_logger().error(f'/mixing/trace rejected: {exc}')
            return
        for row in rows:
            if row[0] >= 0:                # one robot: the row names its trial
                self.traces.setdefault(int(row[0]), []).append(row)
            else:                          # several: its robot's next report says which trial it was
                self.robot_rows.setdefault(int(row[7]), []).append(row)
        self.steps_recorded += len(rows)
        self.finish_ready()

    def diagnostics_callback(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == TRIAL_STATUS:
                try:
                    report = from_status(st)
                except TrialReportError as exc:
                    self.get_logger().error(f'{exc}; not recorded')
                    continue
                self.results[report.index] = report
        self.finish_ready()

    def finish_ready(self) -> None:
        """Log, in order, every trial whose result and all of whose steps have arrived."""
        if not self.ready:
            return
        while self.next_index in self.results:
            report = self.results[self.next_index]
            if report.robot is not None and self.next_index not in self.traces:
                # several robots: the first `traced` rows of its robot not yet logged are this trial's
                pending = self.robot_rows.get(report.robot, [])
                n = report.traced or 0
                if len(pending) < n:
                    return                 # its last steps are still on their way
                self.traces[self.next_index] = pending[:n]
                del pending[:n]
            rows = self.traces.get(self.next_index, [])
            # /mixing/trace and /diagnostics are two topics, with no order between them: a report can
            # overtake the trial's last rows (and the next trial's report too, on a busy machine). The
            # report says how many rows the policy published; a policy that does not say is waited for
            # until a later trial's rows or report arrive.
            if report.traced is not None:
                if len(rows) < report.traced:
                    return                 # its last steps are still on their way
                expected = report.traced
            else:
                if len(rows) < report.steps and self.next_index + 1 not in self.traces and \
                        self.next_index + 1 not in self.results:
                    return
                expected = report.steps
            if len(rows) != expected:
                self.lost_steps += abs(expected - len(rows))
            self.log_trial(rows, report)
            del self.results[self.next_index]
            self.traces.pop(self.next_index, None)
            self.next_index += 1
            self.trial_logged()

    def log_trial(self, rows: list, report: TrialReport) -> None:
        if rows:                           # the whole trial at once: one flush, not one per 25 steps
            a = np.asarray(rows)
            self.rec.steps(a[:, 1], a[:, 2:4], a[:, 6])
        end, t = (report.end, report.end_time) if report.end is not None and report.end_time is not None \
            else (None, None)
        self.rec.trial_end(report.kind, report.outcome, end, time_to_goal=report.time_to_goal,
                           learn_trials=report.trial, t=t)
        self.recorded += 1
        if report.trial is not None:
            self.trials = report.trial
        # every learning report carries the pure means once known (a resumed run has run its baselines before)
        self.rec.pure_lines((('dirichlet', report.pure_dirichlet), ('neumann', report.pure_neumann)))
        points = report.eval_points or 0
        if points > self.rec.eval_points:
            self.rec.eval_points = points
            self.rec.learning_point(self.trials, report.last_eval, report.crashes)

    def destroy_node(self):
        if self.owns_recorder and self.rec is not None:
            self.rec.close()
        return super().destroy_node()


def main(args=None):
    spin_node(RecorderNode, 'hnav_recorder', args, (ValueError, OSError, RecordingError))


if __name__ == '__main__':
    main()
