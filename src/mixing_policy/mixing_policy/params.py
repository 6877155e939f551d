"""Parameters of the mixing_policy node (ROS-free; see hnav_ros.params).

The ones that are fields of :class:`mixing_policy.controller.ControllerParams`,
:class:`robot_sim.dynamics.SimParams` (``max_steps``) or :class:`mixing_policy.learner_config.LearnerConfig`
(``learner.*``) take their default, range and choices from the field (``ParamSpec.of``): one source for
the node and the dataclass.
"""
from dataclasses import fields as dc_fields

from hnav_ros.params import AUTOSTART, ParamSpec
from robot_sim.dynamics import SimParams

from .controller import ControllerParams
from .learner_config import LearnerConfig, SessionConfig, config_docs

PARAMS = (
    ParamSpec('k', 0.0, 'Mixing coefficient of the fixed policy (eval, idle): 0 = Dirichlet, 1 = Neumann.',
              range=(0.0, 1.0)),
    ParamSpec.of(ControllerParams, 'v_max', 'Speed cap (m/s); 0 = no cap (the paper\'s dynamics: |a| <= a_max '
                 'is the only constraint). config/cruise/ holds the capped setup.'),
    ParamSpec.of(ControllerParams, 'a_max', 'Largest acceleration norm the controller commands (m/s^2).'),
    ParamSpec.of(ControllerParams, 'dt', 'Control period (s): must equal the sim\'s dt (the safety filter '
                 'looks one step ahead).'),
    ParamSpec.of(SimParams, 'max_steps', 'The sim\'s timeout in steps (a failed evaluation counts as that '
                 'long).'),
    ParamSpec.of(ControllerParams, 'kp', 'PD gain on the velocity error (1/s).'),
    ParamSpec.of(ControllerParams, 'feedforward', 'Gain of the turn feed-forward added to the PD law: the '
                 'acceleration that turns the velocity with the mixed field over the next step (0 = plain PD).'),
    ParamSpec.of(ControllerParams, 'brake_fraction', 'Fraction of a_max the braking governor plans with.'),
    ParamSpec.of(ControllerParams, 'margin', 'Distance (m) the governor keeps from configuration-space walls '
                 '(near rest where no speed is safe at it: creep_margin).'),
    ParamSpec.of(ControllerParams, 'creep_margin', 'Distance (m) kept instead of margin near rest where no speed '
                 'is safe at margin (a passage that turns within less than margin): the robot creeps through '
                 'instead of standing still; no effect unless below margin.'),
    ParamSpec.of(ControllerParams, 'governor', 'Speed envelope: streamline (braking and cornering along the '
                 'mixed field\'s streamline ahead), directional (braking along the straight ray), isotropic or '
                 'off (needs v_max > 0).'),
    ParamSpec.of(ControllerParams, 'lat_fraction', 'streamline envelope: lateral acceleration planned in '
                 'turns, as a fraction of a_max.'),
    ParamSpec.of(ControllerParams, 'turn_brake_tries', 'Safety filter: turns its turn_brake override tries '
                 'before braking straight (the PD\'s turning part, then half, a quarter, ...; 1 = the PD\'s only).'),
    ParamSpec.of(ControllerParams, 'lookahead_points', 'streamline envelope: most streamline samples '
                 'integrated ahead.'),
    ParamSpec('mode', 'eval', 'eval: fixed k from each start, then stop; learn: learn k(s) online; '
              'idle: control only.', choices=('eval', 'learn', 'idle')),
    ParamSpec('starts', [], 'Star starts, flat [x0, y0, x1, y1, ...] (m).'),
    ParamSpec('learner', 'harmonic', 'learn: harmonic (k(s) over the two fields) or primitive (the 9 raw '
              'accelerations, the paper\'s baseline).', choices=('harmonic', 'primitive')),
    ParamSpec.of(SessionConfig, 'trials', 'learn: learning trials.'),
    ParamSpec.of(SessionConfig, 'eval_every', 'learn: greedy evaluation from the stars after this many trials.'),
    ParamSpec.of(SessionConfig, 'seed', 'learn: seed of start draws and exploration.'),
    ParamSpec('checkpoint', '', 'learn: checkpoint file, rewritten after every trial ("" = none).'),
    ParamSpec('policy_checkpoint', '', 'eval: drive the greedy k(s) learned in this checkpoint file (an hnav '
              'run\'s checkpoint.pt) instead of the fixed k ("" = the fixed k).'),
    ParamSpec('resume', False, 'learn: continue from the checkpoint file.'),
    ParamSpec('results', '', 'learn: JSON file the session results are written to when done ("" = none).'),
    ParamSpec('robots', 1, 'learn: robots feeding the one learner. 1: the robot in the root namespace (/odom, '
              '...); N > 1: robots <robot_prefix>0 .. N-1 (/robot_0/odom, ...), stepped in rounds.',
              range=(1, 256)),
    ParamSpec('robot_prefix', 'robot_', 'Namespace prefix of the robots when robots > 1.'),
    ParamSpec('stall_timeout', 3.0, 'A trial with no /odom for this long (wall s; the sim died or restarted) is '
              'abandoned: learning goes back to the last checkpoint and the trial is redone.', range=(0.05, 3600.0)),
    ParamSpec('resend_timeout', 1.0, 'Re-send a trial start after this long without an answer (wall s).',
              range=(0.01, 60.0)),
    ParamSpec('frame_id', 'map', 'Frame of the start states.'),
    ParamSpec('trace_every', 20, 'Steps per /mixing/trace message (while subscribed).', range=(1, 100000)),
    AUTOSTART,
) + tuple(ParamSpec.of(LearnerConfig, f.name, 'learn: ' + config_docs()[f.name],
                                name=f'learner.{f.name}')
          for f in dc_fields(LearnerConfig))
