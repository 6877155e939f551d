"""The field node: loads a Nav2 map, solves both harmonic potentials and latches their descent grids.

Publishes (all latched, TRANSIENT_LOCAL):
  /map (nav_msgs/OccupancyGrid), /harmonic/dirichlet/gradient and /harmonic/neumann/gradient
  (std_msgs/Float32MultiArray, unit descent directions, dims rows x cols x xy),
  /harmonic/dirichlet/potential and /harmonic/neumann/potential (std_msgs/Float64MultiArray, rows x cols:
  p = 1 - phi_D, 1 on the goal and 0 at walls, and phi_N, 0 on the goal; 0 outside the free space),
  /harmonic/clearance (Float32MultiArray, metres to the nearest configuration-space obstacle),
  /harmonic/goal (geometry_msgs/PoseStamped, the goal the grids were solved for).
Subscribes: /goal_pose (geometry_msgs/PoseStamped): re-solves and republishes the grids that changed (the
  clearance of the same map is not sent again) and the goal; a goal off the map or
  in a wall, or in a frame other than frame_id (there is no tf), is rejected with a log line and the
  current goal is kept.
"""
from __future__ import annotations

import threading
import time

import numpy as np

from geometry_msgs.msg import PoseStamped
from hnav_ros import qos
from hnav_ros.conversions import grid_to_msg, map_to_msg
from hnav_ros.lifecycle import ManagedNode
from hnav_ros.node_main import spin_node
from hnav_ros.ros_params import declare_parameters
from nav_msgs.msg import OccupancyGrid
from std_msgs.msg import Float32MultiArray, Float64MultiArray

from .fields import FieldError, compute_fields, neumann_streamline_warning, side_by_side_hint
from .resolve import GoalResolver
from .maps import MapError, load_map
from .params import PARAMS

#: The capacitance re-solver is prepared (in a background thread, after the first solve) on maps of at most
#: this many free cells; larger maps re-solve directly (its factors would cost gigabytes and tens of seconds).
RESOLVER_MAX_CELLS = 300_000


class FieldNode(ManagedNode):
    """Thin adapter around :func:`harmonic_field.fields.compute_fields` (a managed node).

    configure: load the map, solve for the start-up goal; activate: publish /map and the grids (latched)
    and accept /goal_pose; deactivate: ignore /goal_pose; cleanup: drop the map, the fields, the topics.
    """

    def __init__(self, **kwargs):
        super().__init__('harmonic_field', **kwargs)
        self.p = declare_parameters(self, PARAMS)
        if not self.p['map_yaml']:
            raise MapError('harmonic_field: parameter map_yaml is empty (give a Nav2 map YAML file)')
        goal = self.p['goal']
        if len(goal) != 2:
            raise FieldError(f'harmonic_field: parameter goal must be [x, y], got {goal!r}')
        self.fields = None
        self.omap = None
        self.resolver = None
        self._resolver_job = None
        self._finish = None             # the deferred streamline check of the fields just solved
        self._finishing = None          # (fields, thread, result box) of the one running
        self._finish_timer = None
        self._published = {}            # the grid last published on each topic (publish_fields)
        self.autostart(self.p['autostart'])

    def configure(self) -> None:
        self.omap = load_map(self.p['map_yaml'])
        self.map_pub = self.create_publisher(OccupancyGrid, qos.MAP, qos.LATCHED)
        self.grid_pubs = {name: self.create_publisher(Float32MultiArray, topic, qos.LATCHED)
                          for name, topic in qos.GRADIENT.items()}
        self.potential_pubs = {name: self.create_publisher(Float64MultiArray, topic, qos.LATCHED)
                               for name, topic in qos.POTENTIAL.items()}
        self.clearance_pub = self.create_publisher(Float32MultiArray, qos.CLEARANCE, qos.LATCHED)
        self.goal_pub = self.create_publisher(PoseStamped, qos.ACTIVE_GOAL, qos.LATCHED)
        self.goal_sub = self.create_subscription(PoseStamped, qos.GOAL_POSE, self.goal_callback,
                                                 qos.RELIABLE)
        goal = self.p['goal']
        self.solve((float(goal[0]), float(goal[1])))      # raises on a bad start-up goal
        self.prepare_resolver()

    def prepare_resolver(self) -> None:
        """Factorise the goal-independent operators for live goals in a background thread; the first goal
        change waits for it. The start-up fields are not touched. SuperLU releases the GIL while it
        factorises; CHOLMOD (cvxopt, maps up to ``resolve.CHOLMOD_MAX_CELLS``) holds it: about 0.2 s on
        the office map, once per map."""
        self.resolver, self._resolver_job = None, None
        if (self.p['live_goal_solver'] == 'direct' or self.p['solver'] != 'direct'
                or int(self.fields.free.sum()) > RESOLVER_MAX_CELLS):
            return
        omap, goal = self.omap, self.fields.goal_xy
        box = {}

        def build():
            try:
                box['resolver'] = GoalResolver(omap, goal, goal_radius=self.p['goal_radius'],
                                               robot_radius=self.p['robot_radius'])
            except (FieldError, ValueError, MemoryError) as exc:
                box['error'] = exc

        job = threading.Thread(target=build, name='goal_resolver', daemon=True)
        job.start()
        self._resolver_job = (job, box)

    def _take_resolver(self):
        if self.resolver is None and self._resolver_job is not None:
            job, box = self._resolver_job
            job.join()
            self._resolver_job = None
            self.resolver = box.get('resolver')
            if 'error' in box:
                self.get_logger().warning(f'live goals re-solve directly: {box["error"]}')
        return self.resolver

    def activate(self) -> None:
        self.map_pub.publish(map_to_msg(self.omap, self.p['frame_id']))
        self.publish_fields()

    def cleanup(self) -> None:
        for ent in [self.map_pub, self.clearance_pub, self.goal_pub, *self.grid_pubs.values(),
                    *self.potential_pubs.values()]:
            self.destroy_publisher(ent)
        self.destroy_subscription(self.goal_sub)
        self._stop_finishing()
        self._take_resolver()
        self._published = {}
        self.fields = None
        self.omap = None
        self.resolver = None

    def goal_callback(self, msg: PoseStamped) -> None:
        if not self.lc_active:
            self.get_logger().warning('goal ignored: the node is not active')
            return
        frame = msg.header.frame_id
        if frame not in ('', self.p['frame_id']):   # no tf here: a goal in another frame cannot be placed
            self.get_logger().error(f'goal rejected, keeping the current one: it is in frame {frame!r}, the map '
                                    f'is {self.p["frame_id"]!r} (there is no tf to transform it)')
            return
        goal = (msg.pose.position.x, msg.pose.position.y)
        try:
            self.solve(goal, live=True)
        except FieldError as exc:
            self.get_logger().error(f'goal rejected, keeping the current one: {exc}')
            return
        self.publish_fields(changed_only=True)
        if self._finish is not None:
            self._start_finishing()

    # -- the deferred streamline check of a live goal -----------------------------------------------
    def _start_finishing(self) -> None:
        """Run the stagnation repair (its streamline trace) of the fields just published in a thread; a
        timer takes the result back to the executor (:meth:`_poll_finishing`)."""
        fields, finish, box = self.fields, self._finish, {}
        self._finish = None

        def run():
            try:
                box['fields'] = finish()
            except Exception as exc:    # noqa: BLE001 - reported by the poll, on the executor
                box['error'] = exc

        thread = threading.Thread(target=run, name='live_goal_streamlines', daemon=True)
        thread.start()
        self._finishing = (fields, thread, box)
        if self._finish_timer is None:
            self._finish_timer = self.create_timer(0.005, self._poll_finishing)

    def _stop_finishing(self) -> None:
        if self._finish_timer is not None:
            self.destroy_timer(self._finish_timer)
        self._finish_timer, self._finishing, self._finish = None, None, None

    def _poll_finishing(self) -> None:
        if self._finishing is None:
            self._stop_finishing()
            return
        fields, thread, box = self._finishing
        if thread.is_alive():
            return
        self._stop_finishing()
        if self.fields is not fields:       # a newer goal replaced these fields meanwhile
            return
        if 'error' in box:
            self.get_logger().error(f'the streamline check of goal {fields.goal_xy} failed: {box["error"]!r}; '
                                    'keeping the published fields')
            return
        final = box['fields']
        self.fields = final
        info = final.stats['neumann']
        text = neumann_streamline_warning(final)
        if final.stats['resolve']['candidate_kept']:
            if text is None:
                self.get_logger().info(f'goal {fields.goal_xy}: streamline check passed (repair radius '
                                       f'{info["stagnation_radius"]}), the published fields stand')
            else:
                self.get_logger().warning(f'goal {fields.goal_xy}: {text}; the published fields stand (no repair '
                                          'did better)')
            return
        radius = info['stagnation_radius']
        how = (f'grew the stagnation repair to {radius} cells' if radius is not None else
               'dropped the stagnation repair (every radius left more streamlines failing)')
        self.get_logger().warning(f'goal {fields.goal_xy}: the streamline check {how}; republishing the Neumann '
                                  'directions' + ('' if text is None else f'; {text}'))
        if self.lc_active:
            self.publish_fields(changed_only=True)

    def solve(self, goal_xy: tuple[float, float], live: bool = False) -> None:
        t0 = time.perf_counter()
        resolver = self._take_resolver() if live else None
        how = ''
        self._finish = None
        if resolver is not None:
            if self.p['live_goal_solver'] == 'capacitance':
                fields, self._finish = resolver.solve_deferred(goal_xy)
            else:
                fields = resolver.solve(goal_xy)
            info = fields.stats['resolve']
            how = (' (capacitance re-solve, certified relative error <= '
                   f'{info["error_bound"]:.1e}'
                   + ('; the streamline check follows)' if self._finish is not None else ')')
                   if info['fallback'] is None else
                   f' (direct: the capacitance re-solve fell back: {info["fallback"]})')
        else:
            fields = compute_fields(self.omap, goal_xy, goal_radius=self.p['goal_radius'],
                                    robot_radius=self.p['robot_radius'], method=self.p['solver'],
                                    parallel_bytes=self.p['parallel_solve_gb'] * 1e9)
            if fields.stats.get('solver') == 'cholmod':     # a large map, cvxopt installed
                how = ' (CHOLMOD, the Neumann solve forked)' if fields.stats['neumann'].get('forked') else ' (CHOLMOD)'
            if (hint := side_by_side_hint(fields)) is not None:
                self.get_logger().info(hint, once=True)
        self.fields = fields
        if fields.cut_off_cells:
            self.get_logger().warning(f'{fields.cut_off_cells} free cells are not connected to the goal; '
                                      'they are treated as obstacles')
        if (text := neumann_streamline_warning(fields)) is not None:
            self.get_logger().warning(text)
        self.get_logger().info(f'fields solved for goal ({goal_xy[0]:.2f}, {goal_xy[1]:.2f}) in '
                               f'{time.perf_counter() - t0:.3f} s{how}')

    def publish_fields(self, changed_only: bool = False) -> None:
        """Publish the grids and the goal (latched). ``changed_only``: leave out a grid equal to the one
        last published on its topic (a new goal on the same map keeps the clearance; a repair after
        publishing changes only the Neumann directions): every topic's latched message stays current,
        and the policy gets the grids it needs sooner."""
        fields = self.fields
        last = self._published if changed_only else {}
        for name, pub, grid, double in (
                ('dirichlet', self.grid_pubs['dirichlet'], fields.dir_dirichlet, False),
                ('neumann', self.grid_pubs['neumann'], fields.dir_neumann, False),
                ('clearance', self.clearance_pub, fields.clearance, False),
                ('p_dirichlet', self.potential_pubs['dirichlet'], fields.p_dirichlet, True),
                ('phi_neumann', self.potential_pubs['neumann'], fields.phi_neumann, True)):
            old = last.get(name)
            if old is not None and (old is grid or np.array_equal(old, grid)):
                continue
            pub.publish(grid_to_msg(grid, double=double))
            self._published[name] = grid          # the fields' grids are read-only: kept, not copied
        goal = PoseStamped()
        goal.header.frame_id = self.p['frame_id']
        goal.header.stamp = self.get_clock().now().to_msg()
        goal.pose.position.x, goal.pose.position.y = (float(v) for v in fields.goal_xy)
        goal.pose.orientation.w = 1.0
        self.goal_pub.publish(goal)


def main(args=None):
    spin_node(FieldNode, 'harmonic_field', args, (MapError, FieldError, ValueError))


if __name__ == '__main__':
    main()
