#!/usr/bin/env python3
"""Policy step latency: the learning session's act() (network inversion, PD command), percentiles.

Usage: scripts/with_env.sh python benchmarks/policy_step.py [--trials 100] [--env two_room] [--seed 0]

Runs a headless learning session and times every ``LearningSession.act`` call with perf_counter: on a
decision step (every ``decision_steps`` steps) it inverts the network for the greedy k (gradient
ascent from several starts plus the dense check) and runs the PD controller; on the other steps it
only runs the PD controller with the k in force. The TD update of the previous decision does not
change the command, so ``act`` leaves it pending and the policy node makes it (``settle()``) after it
has sent the command, while the robot steps; this benchmark calls ``settle()`` after each ``act`` as
the node does and times it apart. Percentiles are printed for the command of decision steps of
learning trials (the expensive ones), for the update after it, for both together, for all learning
steps, and for every step. Issue 8's target: policy step p99 < 1 ms, for the command (``decision``).
The last line is a JSON summary (``decision``: the command; ``update``: the deferred update;
``decision_with_update``: the two together, as one call made them before).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--env', default='two_room')
    parser.add_argument('--trials', type=int, default=100)
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    import torch
    torch.set_num_threads(1)
    from harmonic_nav.envs import load_environment
    from harmonic_nav.headless import build_session, build_world
    from mixing_policy.driver import settle_heap
    from mixing_policy.session import SessionConfig

    world = build_world(load_environment(args.env))
    session = build_session(world, SessionConfig(trials=args.trials, eval_every=args.trials, seed=args.seed))
    sim = world.sim()
    settle_heap()               # as the policy node and the headless trainer do before the first trial
    every = session.learner_cfg.decision_steps
    times = {'decision': [], 'update': [], 'decision_with_update': [], 'learn': [], 'all': []}
    clock = time.perf_counter
    while (trial := session.next_trial()) is not None:
        sim.reset(np.asarray(trial.pos, float), np.asarray(trial.vel, float))
        while True:
            decision = session.lanes[0].step % every == 0
            t = clock()
            acc, _k = session.act(sim.pos, sim.vel)
            t1 = clock()
            session.settle()            # as the node does once the command is sent
            t2 = clock()
            dt = t1 - t
            times['all'].append(dt)
            if trial.kind == 'learn':
                times['learn'].append(dt)
                if decision:
                    times['decision'].append(dt)
                    times['update'].append(t2 - t1)
                    times['decision_with_update'].append(t2 - t)
            r = sim.step(acc)
            if r.event is not None:
                session.end_trial(r.event, r.pos, r.vel, r.steps, r.t)
                break
    out = {'benchmark': 'policy_step', 'env': args.env, 'trials': args.trials, 'decision_steps': every,
           'machine': platform.machine(), 'cpus': os.cpu_count()}
    print(f'{"steps":>22} {"n":>7} {"p50 ms":>7} {"p90 ms":>7} {"p99 ms":>7} {"max ms":>7}')
    for name, label in (('decision', 'learning decision'), ('update', 'its deferred update'),
                        ('decision_with_update', 'decision + update'), ('learn', 'every learning step'),
                        ('all', 'every step')):
        a = np.array(times[name]) * 1e3
        row = {'n': int(a.size), 'p50_ms': float(np.percentile(a, 50)), 'p90_ms': float(np.percentile(a, 90)),
               'p99_ms': float(np.percentile(a, 99)), 'max_ms': float(a.max())}
        out[name] = {k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}
        print(f'{label:>22} {row["n"]:>7} {row["p50_ms"]:>7.3f} {row["p90_ms"]:>7.3f} {row["p99_ms"]:>7.3f} '
              f'{row["max_ms"]:>7.2f}')
    out['target_p99_ms'] = 1.0
    out['target_met'] = out['decision']['p99_ms'] < 1.0
    print(json.dumps(out))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
