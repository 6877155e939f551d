"""The Python runner (no launch files): the three nodes in one executor, or each in its own process.

In one process (the default) the nodes share a private :class:`rclpy.context.Context` and one
executor (ros2/examples ``executors/composed.py``; rclpy's EventsExecutor by default). With
``processes=True`` each node
runs as ``python -m <package>.<node>`` with the same ``--ros-args`` and the runner keeps only a small
collector node. Either way the runner learns the results from /diagnostics, like any other client.

The three nodes are managed (lifecycle) nodes. The runner starts them with ``autostart:=false`` and
drives their transitions through each node's ``~/change_state`` service, as Nav2's lifecycle manager
does: configure all (field, sim, policy), then activate all; on shutdown deactivate in reverse order
(the policy node saves its checkpoint) and clean up, before the processes are stopped.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from hnav_ros import qos
from hnav_ros.stop_signals import StopSignals
from hnav_ros.trial_report import SESSION_STATUS, TRIAL_STATUS, TrialReportError, from_status
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.experimental import EventsExecutor
from rclpy.node import Node

from .envs import Environment
from .errors import RunnerError  # noqa: F401  (re-exported)

#: rclpy's EventsExecutor (rclpy.experimental) runs the lockstep loop about 3x faster than the
#: SingleThreadedExecutor on these machines (benchmarks/loop.py measures both).
EXECUTORS = {'events': EventsExecutor, 'single': SingleThreadedExecutor}

NODE_MODULES = ('harmonic_field.field_node', 'robot_sim.sim_node', 'mixing_policy.policy_node')
NODE_NAMES = {'field': 'harmonic_field', 'sim': 'robot_sim', 'policy': 'mixing_policy'}

#: seconds a node may take to answer a lifecycle transition (configure solves both fields)
TRANSITION_TIMEOUT = 120.0
#: seconds between two looks at a node's state while its answer to a transition request is awaited
STATE_CHECK_S = 5.0
#: times the runner restarts one node process that died (processes mode) before it gives up
MAX_RESTARTS = 3
#: a node process's exit code for a configuration it refuses (hnav_ros.node_main): never restarted
CONFIG_ERROR_EXIT = 2


#: seconds the recorder process may take to come up (imports, discovery)
RECORDER_START_TIMEOUT = 60.0

#: seconds the runner waits for the MCAP bag to match the loop's writers before the loop starts
BAG_MATCH_TIMEOUT = 10.0
#: niceness added to the recorder process: on a busy machine the control loop gets the CPU first and
#: the recorder the time it leaves (benchmarks/loop.py: the loop's rate with the recorder against
#: without it, median of six pairs, 0.90 at the same priority, 1.01 at nice 10; the recorder still
#: logged the last trial within 0.1 s of the loop's end)
RECORDER_NICE = 10


def _die_with_parent() -> None:
    """In a child process: get SIGTERM when the runner dies (even by SIGKILL), so no node is orphaned."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)     # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def stop_process(proc: subprocess.Popen, timeout: float, sig: int | None = None) -> None:
    """Send ``sig`` (if given and ``proc`` still runs), wait up to ``timeout`` s for it to end, else kill it."""
    if sig is not None and proc.poll() is None:
        proc.send_signal(sig)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def spawn(argv: list[str], env: dict | None, stdout=subprocess.DEVNULL, nice: int = 0,
          cpus: set[int] | None = None) -> subprocess.Popen:
    """A child process of the runner: a node, the recorder or the bag (ends when the runner ends).

    In a process group of its own: Ctrl-C in a terminal reaches the runner only, which then brings the
    nodes down in order and stops them (:meth:`Graph.shutdown`), instead of every process stopping on
    its own at once (and the runner restarting the nodes it sees end). ``nice``: added to its niceness
    (a lower CPU priority). ``cpus``: the CPUs it may run on (:func:`cpu_pins`; None: any).
    """
    def setup():
        _die_with_parent()
        if nice:
            os.nice(nice)
        if cpus:
            os.sched_setaffinity(0, cpus)
    return subprocess.Popen(argv, env=env, stdout=stdout, stderr=None, preexec_fn=setup, process_group=0)


class ResultCollector(Node):
    """Listens to /diagnostics for the policy node's trial reports and its 'done' (or 'failed').

    ``trials``: each report as :meth:`hnav_ros.trial_report.TrialReport.as_dict` (a malformed one is
    logged and skipped), once per trial index.
    """

    def __init__(self, **kwargs):
        super().__init__('hnav_runner', **kwargs)
        self.trials: list[dict] = []
        self.done = False
        self.failed = ''
        self.seen: set[int] = set()     # trial indices reported (a restarted policy may report one again)
        self.recorded = -1              # trials the recorder node has logged (-1: no status yet)
        self.recorder_lost = 0          # steps the recorder logged no row for (its status says)
        self.bag_messages = -1          # messages the MCAP bag has written (-1: no status yet)
        self.bag_loop_publishers = -1   # loop publishers (/odom, /cmd_accel) the bag has matched
        self.sub = self.create_subscription(DiagnosticArray, qos.DIAGNOSTICS, self.callback, qos.EVENTS)

    def callback(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if st.name == TRIAL_STATUS:
                try:
                    report = from_status(st)
                except TrialReportError as exc:
                    self.get_logger().error(f'{exc}; ignored')
                    continue
                if report.index in self.seen:
                    continue
                self.seen.add(report.index)
                self.trials.append(report.as_dict())
                continue
            v = {kv.key: kv.value for kv in st.values}
            if st.name == 'hnav_bag/status':
                self.bag_messages = int(v.get('messages', 0))
                self.bag_loop_publishers = int(v.get('loop_publishers', -1))
            elif st.name == 'hnav_recorder/status':
                self.recorded = int(v.get('trials', 0))
                self.recorder_lost = int(v.get('lost_steps', 0))
            elif st.name == SESSION_STATUS:
                if st.message == 'done':
                    self.done = True
                elif st.message == 'failed':
                    self.failed = v.get('reason', 'failed')


@dataclass
class Graph:
    """A running harmonic_nav graph (in-process nodes or child processes) plus its collector."""

    context: Context
    executor: object
    collector: ResultCollector
    nodes: list = field(default_factory=list)
    procs: list = field(default_factory=list)
    recorder_proc: subprocess.Popen | None = None
    bag_proc: subprocess.Popen | None = None
    managed: list = field(default_factory=list)      # node names, in start-up order
    _lc_clients: dict = field(default_factory=dict)
    commands: list = field(default_factory=list)     # (node name, argv) of each entry of procs
    cpus: dict = field(default_factory=dict)         # node name -> the CPUs its process runs on (None: any)
    supervise: bool = False                          # restart a node process that dies
    restarts: dict = field(default_factory=dict)     # node name -> restarts so far
    envvars: dict | None = None
    tmpdir: str | None = None                        # files of this graph (the robots' params file)
    stops: StopSignals = field(default_factory=StopSignals)   # Ctrl-C acts between spins, never in a callback

    def spin_once(self, timeout_sec: float = 0.05) -> None:
        """One ``spin_once`` of the graph's executor; ``KeyboardInterrupt`` after it on SIGINT or SIGTERM."""
        self.stops.spin_once(self.executor, timeout_sec)

    def spin_until(self, predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            for i, p in enumerate(self.procs):
                if p.poll() is not None:
                    name = self.commands[i][0] if i < len(self.commands) else p.args[2]
                    if p.returncode == CONFIG_ERROR_EXIT:     # it would refuse the same again: no restart
                        raise RunnerError(f'{p.args[2]} refused its configuration (exit code {p.returncode}; '
                                          f'its one-line error is above)')
                    if not self.supervise or self.restarts.get(name, 0) >= MAX_RESTARTS:
                        raise RunnerError(f'{p.args[2]} exited with code {p.returncode}')
                    self.restart(i)
            r = self.recorder_proc
            if r is not None and r.poll() is not None:
                print(f'hnav: error: the recorder exited with code {r.returncode}; the run goes on unrecorded',
                      file=sys.stderr)
                self.recorder_proc = None
            self.spin_once(0.05)
        return predicate()

    def wait_recorder(self, timeout: float = 30.0) -> bool:
        """After the session: wait until the recorder has logged every trial the collector saw."""
        if self.recorder_proc is None:
            return True
        return self.spin_until(lambda: self.recorder_proc is None or
                               self.collector.recorded >= len(self.collector.trials), timeout)

    # -- lifecycle ------------------------------------------------------------------------------
    def _client(self, name: str, srv: str):
        key = (name, srv)
        if key not in self._lc_clients:
            srv_type = ChangeState if srv == 'change_state' else GetState
            self._lc_clients[key] = self.collector.create_client(srv_type, f'/{name}/{srv}')
        return self._lc_clients[key]

    def _call(self, name: str, srv: str, request, timeout: float, reached=None):
        """Call a lifecycle service, and call again whenever a new server of it appears, until ``timeout``.

        A node process that was just restarted is seen twice for a while: the dead one's service stays
        in the DDS graph until its lease runs out, and a request sent before the new one was discovered
        went to the dead one only and is never answered. So the request goes out again when the number
        of servers rises above the least seen since it was sent. A live node that is merely busy (its
        configure solves both fields: 20 s on the Nav2 warehouse) gets no copies: re-sending every 5 s
        made it refuse each copy with an error in its log ('Unable to start transition 1 from current
        state inactive').

        An answer can also be lost: a node whose DDS writer of the answer has not matched this process's
        reader yet drops it after a while ('failed to send response (timeout)' in its log; seen with four
        sims starting at once). ``reached``: called every STATE_CHECK_S seconds while no answer came; when
        it returns True the request is taken as carried out, and None is returned.
        """
        client = self._client(name, srv)
        full = f'/{name}/{srv}'
        deadline = time.monotonic() + timeout
        while True:
            if not self.spin_until(client.service_is_ready, max(deadline - time.monotonic(), 0.0)):
                raise RunnerError(f'{name}: no /{name}/{srv} service within {timeout:.0f} s')
            least = [self.collector.count_services(full)]
            future = client.call_async(request)
            looked, carried_out = [time.monotonic()], [False]

            def answered_or_new_server():
                if future.done():
                    return True
                n = self.collector.count_services(full)
                least[0] = min(least[0], n)
                if n > least[0]:
                    return True
                if reached is not None and time.monotonic() - looked[0] >= STATE_CHECK_S:
                    carried_out[0] = reached()
                    looked[0] = time.monotonic()
                return carried_out[0]

            if not self.spin_until(answered_or_new_server, max(deadline - time.monotonic(), 0.0)):
                client.remove_pending_request(future)
                raise RunnerError(f'{name}: /{name}/{srv} did not answer within {timeout:.0f} s')
            if future.done():
                return future.result()
            if carried_out[0]:
                client.remove_pending_request(future)
                return None
            client.remove_pending_request(future)        # a new server: send the request again

    def _state_now(self, name: str) -> str | None:
        """The node's lifecycle state, or None when it does not answer within STATE_CHECK_S / 2 seconds."""
        try:
            return self.state(name, timeout=STATE_CHECK_S / 2)
        except RunnerError:
            return None

    def state(self, name: str, timeout: float = 10.0) -> str:
        """The lifecycle state of a node (``unconfigured``, ``inactive``, ``active``, ...)."""
        return self._call(name, 'get_state', GetState.Request(), timeout).current_state.label

    #: transition -> (its name, the state it leads to)
    TRANSITIONS = {Transition.TRANSITION_CONFIGURE: ('configure', 'inactive'),
                   Transition.TRANSITION_ACTIVATE: ('activate', 'active'),
                   Transition.TRANSITION_DEACTIVATE: ('deactivate', 'inactive'),
                   Transition.TRANSITION_CLEANUP: ('cleanup', 'unconfigured')}

    def transition(self, name: str, transition: int, timeout: float = TRANSITION_TIMEOUT) -> None:
        """Ask ``name`` for a lifecycle transition; a refusal or failure is a RunnerError naming its cause.

        A refusal because the node is already where the transition leads (a re-sent request whose first
        copy was carried out) counts as done.
        """
        label, target = self.TRANSITIONS.get(transition, (str(transition), None))
        req = ChangeState.Request()
        req.transition = Transition(id=transition)
        answer = self._call(name, 'change_state', req, timeout,
                            reached=None if target is None else lambda: self._state_now(name) == target)
        if answer is None or answer.success:      # None: its state shows it done, the answer was lost
            return
        if target is not None and self.state(name) == target:
            return
        node = next((n for n in self.nodes if n.get_name() == name), None)
        why = f': {node.lc_error}' if node is not None and getattr(node, 'lc_error', None) else ' (see its log)'
        raise RunnerError(f'{name}: {label} failed{why}')

    def restart(self, i: int) -> None:
        """Start node process ``i`` again and bring it up; a policy resumes from its checkpoint."""
        name, argv = self.commands[i]
        n = self.restarts[name] = self.restarts.get(name, 0) + 1
        print(f'hnav: warning: {name} exited with code {self.procs[i].returncode}; restarting it '
              f'({n} of {MAX_RESTARTS})', file=sys.stderr)
        argv = list(argv)
        if name == NODE_NAMES['policy']:
            ckpt = next((a.split(':=', 1)[1] for a in argv if a.startswith('mixing_policy:checkpoint:=')), '')
            if ckpt and os.path.isfile(ckpt):
                argv += ['-p', 'mixing_policy:resume:=true']
        self.procs[i] = spawn(argv, self.envvars, cpus=self.cpus.get(name))
        for tr in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            self.transition(name, tr)

    def bring_up(self) -> None:
        """configure every managed node, then activate every one (Nav2's order). With an MCAP bag, the
        loop starts once the bag has matched every /odom and /cmd_accel writer (:meth:`wait_bag`)."""
        for tr in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
            if tr == Transition.TRANSITION_ACTIVATE and self.bag_proc is not None:
                self.wait_bag()
            for name in self.managed:
                self.transition(name, tr)

    def wait_bag(self, timeout: float = BAG_MATCH_TIMEOUT) -> bool:
        """Wait until the bag's subscriptions have matched every writer of the loop's topics that this
        graph sees (the nodes are configured: their writers exist). /odom and /cmd_accel are volatile, so
        steps taken before the match would be missing from the bag; on a loaded machine the match can
        trail the nodes' start by a second. False (and a warning) after ``timeout``: the run goes on."""
        from .mcap_bag import LOOP_TOPICS
        c = self.collector

        def writers() -> int:
            return sum(c.count_publishers(t) for t, _ in c.get_topic_names_and_types() if t.endswith(LOOP_TOPICS))

        # a graph with a sim or a policy of its own has loop writers: wait until this node sees them too
        local = any(name.rsplit('/', 1)[-1] in (NODE_NAMES['sim'], NODE_NAMES['policy']) for name in self.managed)
        if self.spin_until(lambda: ((n := writers()) > 0 or not local) and c.bag_loop_publishers >= n, timeout):
            return True
        print(f'hnav: warning: the MCAP bag matched {max(c.bag_loop_publishers, 0)} of {writers()} /odom and '
              f'/cmd_accel writers within {timeout:.0f} s; it may miss the first steps', file=sys.stderr)
        return False

    def bring_down(self, timeout: float = 10.0) -> None:
        """deactivate (the policy saves its checkpoint) and clean up, in reverse order; best effort."""
        for name in reversed(self.managed):
            for tr, needs in ((Transition.TRANSITION_DEACTIVATE, 'active'),
                              (Transition.TRANSITION_CLEANUP, 'inactive')):
                try:
                    if self.state(name, timeout) == needs:
                        self.transition(name, tr, timeout)
                except RunnerError as exc:
                    print(f'hnav: warning: {exc}', file=sys.stderr)
                    break

    def shutdown(self) -> None:
        self.supervise = False            # a node that ends from here on is not restarted
        if self.managed and rclpy.ok(context=self.context):
            alive = all(p.poll() is None for p in self.procs)
            if alive:
                self.bring_down()
        # the graph's nodes first, the bag last (it records until the end)
        children = self.procs + [p for p in (self.recorder_proc,) if p is not None]
        for p in children:
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in children + [p for p in (self.bag_proc,) if p is not None]:
            if p is self.bag_proc and p.poll() is None:
                p.send_signal(signal.SIGINT)     # it takes what is still arriving first (mcap_bag.drain)
            stop_process(p, timeout=10)
        self.executor.shutdown()
        for n in self.nodes + [self.collector]:
            n.destroy_node()
        rclpy.try_shutdown(context=self.context)
        self.context.destroy()            # its DDS participant too, once nothing uses it
        if self.tmpdir is not None:
            shutil.rmtree(self.tmpdir, ignore_errors=True)
        self.stops.uninstall()


def robot_namespaces(robots: int, prefix: str = 'robot_') -> list[str]:
    """The robots' namespaces: [''] (the root namespace) for one robot, robot_0 .. robot_{N-1} for more.

    >>> robot_namespaces(1), robot_namespaces(3)
    ([''], ['robot_0', 'robot_1', 'robot_2'])
    """
    if isinstance(robots, bool) or not isinstance(robots, int) or robots < 1:
        raise RunnerError(f'--robots must be an integer >= 1, got {robots!r}')
    return [''] if robots == 1 else [f'{prefix}{i}' for i in range(robots)]


def _sim_params(env: Environment, ros_args: list[str]) -> dict:
    """The robot_sim parameters of ``env`` with every ``-p robot_sim:name:=value`` of ``ros_args`` applied.

    Namespaced sims (/robot_i/robot_sim) do not match the ``robot_sim:`` rules of the params file and
    of ``-p`` (those name the node /robot_sim), so the runner hands them these values in a params file
    of their own, under the wildcard key ``/**/robot_sim``.
    """
    from .envs import load_yaml
    values = dict(env.params['robot_sim'])
    for i, a in enumerate(ros_args[:-1]):
        if a == '-p' and ros_args[i + 1].startswith('robot_sim:'):
            name, _, value = ros_args[i + 1][len('robot_sim:'):].partition(':=')
            values[name] = load_yaml(value)
    return values


def namespace_in_use(collector: Node, namespaces: list[str], wait: float = 5.0, executor=None,
                     topics: bool = True, settle: float = 1.0, longest: float = 10.0) -> str | None:
    """A node or topic already in one of ``namespaces`` on this ROS domain (polled while discovery runs).

    ``topics`` false: nodes only. Sims started without their policy node (it runs elsewhere, e.g. on
    another machine) expect that policy's /robot_i/... topics; another sim in the namespace still counts.
    Discovery is watched for ``wait`` s at least, and then for as long as what it finds (node names and
    topics anywhere on the domain) still changed within the last ``settle`` s, up to ``longest`` s: on a
    loaded machine the other graph's names arrive late and one by one (a fixed 3 s wait missed a running
    graph's /robot_0 and /robot_1 in a CI run, and the second graph then drove the first one's sims).
    ``wait`` is 5 s, more than Fast DDS's period of participant announcements (3 s, after a first burst of
    five 100 ms apart): with a 3 s ``wait`` a loaded run saw nothing of the other graph at all, and
    started beside it.
    """
    wanted = {f'/{ns}' for ns in namespaces if ns}

    def look():
        nodes = collector.get_node_names_and_namespaces()
        found_topics = collector.get_topic_names_and_types() if topics else []
        for name, ns in nodes:
            if ns in wanted:
                return f'node {ns}/{name}', None
        for topic, _types in found_topics:
            if any(topic.startswith(w + '/') for w in wanted):
                return f'topic {topic}', None
        return None, (frozenset(nodes), frozenset(t for t, _ in found_topics))

    start = time.monotonic()
    seen, changed = None, start
    while True:
        hit, state = look()
        if hit is not None:
            return hit
        now = time.monotonic()
        if state != seen:
            seen, changed = state, now
        if now - start >= longest or (now - start >= wait and now - changed >= settle):
            return None
        if executor is not None:
            executor.spin_once(timeout_sec=0.05)   # an executor, or a Graph (its Ctrl-C between spins)
        else:
            time.sleep(0.05)


def listed_twice(collector: Node, names: list[str]) -> list[str]:
    """The full node names among ``names`` (``robot_sim``, ``robot_0/robot_sim``) that the ROS graph lists more
    than once: a node of another graph with the same name, on the same domain.

    :func:`start_graph` looks once its nodes have answered (or refused) their first transitions, without
    waiting for discovery (the namespace check of several robots waits 5 s and more): by then the other
    graph's participants have usually answered the new ones' announcements (13 of 16 tries beside ``hnav
    up``), not always. A graph that was killed is not listed: its participant cannot answer a new one.
    """
    from collections import Counter
    listed = Counter(f'{ns.rstrip("/")}/{name}'.lstrip('/') for name, ns in collector.get_node_names_and_namespaces())
    return [name for name in names if listed[name] > 1]


def _refuse_beside_another(graph: Graph) -> None:
    """A RunnerError if another graph's nodes have this graph's names (:func:`listed_twice`); the graph then
    leaves its nodes' lifecycle alone on its way down, where a deactivate would reach the other's nodes too
    (a second ``hnav eval`` beside ``hnav up`` left the first graph's nodes unconfigured, its field node
    without its /goal_pose subscription)."""
    if twice := listed_twice(graph.collector, graph.managed):
        graph.managed = []
        raise RunnerError(f'another graph runs on ROS domain {graph.context.get_domain_id()} (it lists '
                          f'{", ".join("/" + n for n in twice)} twice): the two would drive each other\'s robots; '
                          'stop that graph, or run on another ROS_DOMAIN_ID')


#: DDS settings a graph gets unless the environment sets them: discovery stays on this machine (README:
#: running across machines); Fast DDS publishes from the caller's thread (with asynchronous publication a
#: flow-controller thread sends, and the lockstep loop between node processes ran 340 steps/s instead of
#: 448, one robot)
DDS_DEFAULTS = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'LOCALHOST', 'RMW_FASTRTPS_PUBLICATION_MODE': 'SYNCHRONOUS'}


def graph_environment(domain_id: int | None = None, base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment of a graph's processes: ``base`` (default: this process's) with DDS_DEFAULTS where
    it does not set them, and ``ROS_DOMAIN_ID`` when ``domain_id`` is given. A new dict; ``base`` is not changed.

    >>> env = graph_environment(7, {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET', 'ROS_DOMAIN_ID': '3'})
    >>> env['ROS_AUTOMATIC_DISCOVERY_RANGE'], env['RMW_FASTRTPS_PUBLICATION_MODE'], env['ROS_DOMAIN_ID']
    ('SUBNET', 'SYNCHRONOUS', '7')
    """
    env = dict(os.environ if base is None else base)
    for name, value in DDS_DEFAULTS.items():
        env.setdefault(name, value)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    return env


@contextlib.contextmanager
def _dds_settings_of(envvars: Mapping[str, str]):
    """While the runner's own context is made: the DDS_DEFAULTS of ``envvars`` that this process's
    environment lacks are in it, and are taken out again afterwards (os.environ is left as it was).

    rcl reads the discovery range in ``rclpy.init`` and Fast DDS the publication mode when a context's
    first node makes its participant; rclpy takes neither as an option (only the domain id), so for the
    in-process nodes and the collector this is the one way in. Child processes get ``envvars`` itself.
    """
    added = {name: envvars[name] for name in DDS_DEFAULTS if name not in os.environ and name in envvars}
    os.environ.update(added)
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)


@dataclass(frozen=True)
class _Plan:
    """What :func:`start_graph` starts: every node's ``--ros-args``, the managed nodes and the robots."""

    ros_args: list[str]
    managed: list[str]            # lifecycle-managed node names, in start-up order
    namespaces: list[str]         # [''] for one robot, robot_0 .. robot_{N-1} for more
    sim_names: list[str]          # the sims' full names, one per namespace
    rec_args: list[str]           # the recorder's own -p arguments


def _plan(env: Environment, extra_args: list[str] | None, nodes: tuple[str, ...], robots: int,
          recorder: dict | None) -> _Plan:
    """The arguments of every node: the environment's parameters, autostart off (the runner manages the
    nodes' lifecycle), ``extra_args``, and the number of robots the policy drives."""
    namespaces = robot_namespaces(robots)
    sim_names = [f'{ns}/{NODE_NAMES["sim"]}' if ns else NODE_NAMES['sim'] for ns in namespaces]
    managed = [NODE_NAMES[k] for k in ('field', 'sim', 'policy') if k in nodes]
    ros_args = env.ros_args() + [a for name in managed for a in ('-p', f'{name}:autostart:=false')] + \
        list(extra_args or [])
    if robots > 1:
        ros_args += ['-p', f'mixing_policy:robots:={robots}']
        if 'sim' in nodes:
            managed = [n for name in managed for n in (sim_names if name == NODE_NAMES['sim'] else [name])]
    return _Plan(ros_args, managed, namespaces, sim_names, _recorder_args(env, recorder))


def _recorder_args(env: Environment, recorder: dict | None) -> list[str]:
    """The recorder node's ``-p`` arguments: its sink, path and recording id, and the stars to mark."""
    if recorder is None:
        return []
    rec_args = [f'hnav_recorder:{k}:={v}' for k, v in recorder.items()]
    if env.starts:
        rec_args.append('hnav_recorder:stars:=[' + ', '.join(repr(float(c)) for xy in env.starts for c in xy) + ']')
    return [a for r in rec_args for a in ('-p', r)]


def _open_graph(plan: _Plan, domain_id: int | None, executor: str, envvars: dict[str, str]) -> Graph:
    """The runner's own context (the nodes' ``--ros-args`` are its global arguments), executor and collector."""
    ctx = Context()
    init_kwargs = {'context': ctx, 'args': ['hnav'] + plan.ros_args}
    if domain_id is not None:
        init_kwargs['domain_id'] = domain_id
    with _dds_settings_of(envvars):
        rclpy.init(**init_kwargs)
        ex = EXECUTORS[executor](context=ctx)
        collector = ResultCollector(context=ctx)
    ex.add_node(collector)
    graph = Graph(ctx, ex, collector, envvars=envvars)
    graph.stops.install()
    return graph


def _write_sims_file(graph: Graph, env: Environment, plan: _Plan, nodes: tuple[str, ...]) -> str:
    """Several robots: refuse a namespace in use on this domain, then write the sims' parameters file.

    Without the policy node among ``nodes`` only another node in a namespace is a clash (see
    :func:`namespace_in_use`): the policy that drives these sims may be up already, elsewhere.
    """
    import yaml
    used = namespace_in_use(graph.collector, plan.namespaces, executor=graph, topics='policy' in nodes)
    if used is not None:
        raise RunnerError(f'namespace /{used.split("/")[1]} is already in use on this ROS domain ({used}); '
                          'stop that graph, or run on another ROS_DOMAIN_ID')
    graph.tmpdir = tempfile.mkdtemp(prefix='hnav-robots-')
    sims_file = os.path.join(graph.tmpdir, 'robot_sim.yaml')
    with open(sims_file, 'w') as fh:
        yaml.safe_dump({'/**/robot_sim': {'ros__parameters': _sim_params(env, plan.ros_args)}}, fh)
    return sims_file


def _start_bag(graph: Graph, bag: str) -> None:
    """The MCAP recorder in its own process, listening before any node exists."""
    graph.bag_proc = spawn([sys.executable, '-m', 'harmonic_nav.mcap_bag', '--ros-args', '-p',
                            f'hnav_bag:path:={bag}'], graph.envvars, stdout=None)
    if not graph.spin_until(lambda: graph.collector.bag_messages >= 0 or graph.bag_proc.poll() is not None,
                            RECORDER_START_TIMEOUT) or graph.bag_proc.poll() is not None:
        raise RunnerError(f'the MCAP recorder did not start (writing {bag})')


def _start_recorder(graph: Graph, plan: _Plan) -> None:
    """The recorder node in its own process; one that does not come up leaves the run unrecorded."""
    graph.recorder_proc = spawn([sys.executable, '-m', 'harmonic_nav.recorder_node'] + plan.ros_args +
                                plan.rec_args, graph.envvars, nice=RECORDER_NICE)
    # the loop's topics are volatile: the recorder must listen before the first trial starts
    if not graph.spin_until(lambda: graph.collector.recorded >= 0 or graph.recorder_proc is None,
                            RECORDER_START_TIMEOUT):
        print(f'hnav: error: the recorder did not start within {RECORDER_START_TIMEOUT:.0f} s; '
              'the run goes on unrecorded', file=sys.stderr)
        graph.recorder_proc.kill()
        graph.recorder_proc.wait()
        graph.recorder_proc = None


def cpu_pins(nodes: tuple[str, ...], available: set[int] | None = None) -> dict[str, set[int]]:
    """The CPUs of the policy and of the sims in processes mode: the policy alone on the first CPU this
    process may use, the sims on the others (field, recorder and bag anywhere). {} with fewer than two
    CPUs, or unless the policy and the sims both run here.

    The policy is the critical path of the lockstep rounds. Unpinned, a sim woken by the policy's
    /cmd_accel is often put on the policy's own CPU and runs before it: the policy then spends its time
    in that publish (py-spy --gil: half of its GIL-held samples, one robot or two) instead of answering
    the next robot. Measured, `benchmarks/multi_robot.py` seeds 0 and 1, five alternating pairs, median
    steps/s unpinned / pinned: 1 robot 1,240 / 1,396, 2 robots 1,599 / 2,378, 4 robots 2,484 / 2,374.

    >>> cpu_pins(('field', 'sim', 'policy'), {0, 1, 2})
    {'policy': {0}, 'sim': {1, 2}}
    >>> cpu_pins(('field', 'sim', 'policy'), {3}), cpu_pins(('sim',), {0, 1})
    ({}, {})
    """
    cpus = sorted(os.sched_getaffinity(0) if available is None else available)
    if len(cpus) < 2 or 'policy' not in nodes or 'sim' not in nodes:
        return {}
    return {'policy': {cpus[0]}, 'sim': set(cpus[1:])}


def _spawn_nodes(graph: Graph, plan: _Plan, nodes: tuple[str, ...], sims_file: str | None,
                 pins: dict[str, set[int]]) -> None:
    """Processes mode: each node as ``python -m <module>`` with the graph's arguments and environment,
    on the CPUs ``pins`` gives its kind (:func:`cpu_pins`; any CPU when it gives none)."""
    for key, mod in zip(('field', 'sim', 'policy'), NODE_MODULES):
        if key not in nodes:
            continue
        if key == 'sim' and sims_file is not None:
            for ns, name in zip(plan.namespaces, plan.sim_names):
                argv = [sys.executable, '-m', mod, '--ros-args', '-r', f'__ns:=/{ns}', '--params-file', sims_file]
                graph.commands.append((name, argv))
                graph.cpus[name] = pins.get('sim')
                graph.procs.append(spawn(argv, graph.envvars, cpus=graph.cpus[name]))
            continue
        argv = [sys.executable, '-m', mod] + plan.ros_args
        graph.commands.append((NODE_NAMES[key], argv))
        graph.cpus[NODE_NAMES[key]] = pins.get(key)
        graph.procs.append(spawn(argv, graph.envvars, cpus=graph.cpus[NODE_NAMES[key]]))


def _add_nodes(graph: Graph, plan: _Plan, nodes: tuple[str, ...], sims_file: str | None, classes: tuple) -> None:
    """In-process mode: each node in the runner's context and executor (the context's global arguments
    are the graph's; namespaced sims read the sims' file instead)."""
    for key, cls in zip(('field', 'sim', 'policy'), classes):
        if key not in nodes:
            continue
        if key == 'sim' and sims_file is not None:
            for ns in plan.namespaces:
                node = cls(context=graph.context, namespace=ns, use_global_arguments=False,
                           cli_args=['--ros-args', '--params-file', sims_file])
                graph.nodes.append(node)
                graph.executor.add_node(node)
            continue
        node = cls(context=graph.context)
        graph.nodes.append(node)
        graph.executor.add_node(node)


def start_graph(env: Environment, extra_args: list[str] | None = None, *, processes: bool = False,
                domain_id: int | None = None, executor: str = 'events',
                nodes: tuple[str, ...] = ('field', 'sim', 'policy'), recorder=None,
                bag: str | None = None, supervise: bool = True, robots: int = 1, pin_cpus: bool = True) -> Graph:
    """Start the field, sim and policy nodes for ``env`` (plus ``-p`` style ``extra_args``).

    ``nodes`` picks a subset: tests drive the sim themselves without a policy node, and a graph split
    over machines starts ``('field', 'policy')`` on one and ``('sim',)`` on another (same ROS domain,
    discovery opened: docs/ARCHITECTURE.md, across machines); the runner manages the lifecycle of the
    nodes it starts only.
    ``recorder``: ``{'sink': ..., 'path': ..., 'recording_id': ...}`` starts the recorder node in its own
    process (see :mod:`harmonic_nav.recorder_node`); it may die without stopping the run.
    ``bag``: an MCAP file: every topic is recorded into it by :mod:`harmonic_nav.mcap_bag` (own process,
    started and listening before the nodes exist).
    ``pin_cpus`` (processes mode): the policy alone on one CPU, the sims on the others (:func:`cpu_pins`).
    ``supervise`` (processes mode): a node process that dies is restarted (up to MAX_RESTARTS times)
    and brought up again; the policy resumes from its checkpoint and redoes the interrupted trial.
    ``robots``: N > 1 starts N sims in the namespaces robot_0 .. robot_{N-1} (each its own process in
    processes mode) and tells the policy node to drive them all, feeding one learner. A namespace
    already in use on the domain is a RunnerError before anything starts.
    ``domain_id``: the graph's ROS domain (default: ROS_DOMAIN_ID). Child processes get
    :func:`graph_environment`; this process's environment is left as it was.
    """
    # imported first: a node that cannot be imported fails before anything starts
    from harmonic_field.field_node import FieldNode
    from mixing_policy.policy_node import PolicyNode
    from robot_sim.sim_node import SimNode

    plan = _plan(env, extra_args, nodes, robots, recorder)
    graph = _open_graph(plan, domain_id, executor, graph_environment(domain_id))
    try:
        sims_file = _write_sims_file(graph, env, plan, nodes) if robots > 1 and 'sim' in nodes else None
        if bag is not None:
            _start_bag(graph, bag)
        if recorder is not None:
            _start_recorder(graph, plan)
        if processes:
            graph.supervise = supervise
            _spawn_nodes(graph, plan, nodes, sims_file, cpu_pins(nodes) if pin_cpus else {})
        else:
            _add_nodes(graph, plan, nodes, sims_file, (FieldNode, SimNode, PolicyNode))
        graph.managed = plan.managed
        try:
            graph.bring_up()
        except RunnerError:
            _refuse_beside_another(graph)   # its node refused the transition: say so, not "configure failed"
            raise
        _refuse_beside_another(graph)
    except BaseException:
        graph.shutdown()
        raise
    return graph


def run_eval(env: Environment, k: float, *, processes: bool = False, domain_id: int | None = None,
             timeout: float | None = None, pin_cpus: bool = True, policy_checkpoint: str | None = None) -> list[dict]:
    """One trial from each of the environment's starts through the ROS graph; returns the results.
    ``policy_checkpoint``: drive the greedy k(s) learned in that checkpoint file instead of ``k``."""
    n = len(env.starts)
    max_steps = int(env.params['robot_sim']['max_steps'])
    timeout = timeout if timeout is not None else 60.0 + n * max_steps * 0.01
    extra = ['-p', f'mixing_policy:k:={float(k)!r}', '-p', 'mixing_policy:mode:=eval']
    if policy_checkpoint:
        extra += ['-p', f'mixing_policy:policy_checkpoint:={policy_checkpoint}']
    graph = start_graph(env, extra, processes=processes, domain_id=domain_id, pin_cpus=pin_cpus)
    try:
        if not graph.spin_until(lambda: graph.collector.done or graph.collector.failed, timeout):
            raise RunnerError(f'the graph did not finish {n} trials within {timeout:.0f} s '
                              f'({len(graph.collector.trials)} done)')
        if graph.collector.failed:
            raise RunnerError(f'the policy node stopped: {graph.collector.failed}')
        return [{k: t[k] for k in ('start', 'outcome', 'time_to_goal', 'steps', 'end', 'end_speed')}
                for t in graph.collector.trials]
    finally:
        graph.shutdown()
